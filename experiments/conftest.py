"""Each experiment's folder on the import path, so that its tests import its script by name (the scripts are
not a package: experiments/ is the laboratory, src/ never imports it)."""

import sys
from pathlib import Path

for folder in sorted(Path(__file__).parent.iterdir()):
    if folder.is_dir() and not folder.name.startswith((".", "_")):
        sys.path.insert(0, str(folder))

from tests.conftest import untrained_hpg  # noqa: E402,F401  (the suite's fixture, for the score experiment)
