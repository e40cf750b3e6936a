"""The public API: what `hybridgrasp` exports, and docs/api.md's examples run as they stand."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

import hybridgrasp

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def test_every_exported_name_is_the_object_its_module_defines_and_nothing_heavy_loads_on_import():
    import importlib

    from hybridgrasp._version import __version__

    assert hybridgrasp.__version__ == __version__ and __version__.count(".") == 2
    for name, module in hybridgrasp._EXPORTS.items():
        value = getattr(hybridgrasp, name)
        assert value is getattr(importlib.import_module(module), name), name  # the same object, not a copy
        assert getattr(value, "__module__", module) == module, name  # defined there, not re-exported from elsewhere
    assert set(hybridgrasp.__all__) == {"__version__", *hybridgrasp._EXPORTS}
    code = "import sys, hybridgrasp; print('torch' in sys.modules, 'pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        hybridgrasp.nope  # noqa: B018


@pytest.mark.slow
@pytest.mark.parametrize("index", [0, 1])
def test_the_api_doc_examples_run(tmp_path, index):
    """Each ```python block of docs/api.md, in a fresh interpreter in an empty folder: it must run and print."""
    block = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[index]
    result = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip()
    if index == 0:
        assert (tmp_path / "runs" / "api" / "heuristic.mcap").is_file()
        assert "rows, depth (" in result.stdout
