"""Rows buffered and written as numbered Parquet files, each closed on its own (a kill leaves whole files)."""

from __future__ import annotations

import contextlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class FromLogs(Validated):
    """What every `dataset` command reads and how it writes: the logs, a prefix of their episodes, the files."""

    logs: Positional[tuple[str, ...]]
    """MCAP logs, paths or URLs (`collect` runs, or the rollouts a `train` run recorded)."""
    max_episodes: int | None = None
    """Read only the first this many episodes of the logs, in order (default: all): nested subsets of one log
    for measuring success against data."""
    rows_per_file: int = 512
    """Rows per Parquet file; each file is written and closed on its own."""
    probe_labels: bool = False
    """Relabel each failed grasp that a look-ahead planner probed with the first of its probes that lifted an
    object (a success; `collect --policy dagger`'s logs: the teacher's label at the learner's state)."""
    overwrite: bool = False
    """Replace an existing --out whole (built beside it, then swapped in); without it an existing --out is refused."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.logs:
            raise ValueError("logs must name at least one MCAP file")
        if self.max_episodes is not None:
            require_int("max_episodes", self.max_episodes, 1)
        require_int("rows_per_file", self.rows_per_file, 1)


class ShardWriter:
    """``<prefix>-00000.parquet``, ``<prefix>-00001.parquet``, ...; array values become fixed-size lists of
    float32. Files are compressed and written on a background thread (pyarrow releases the GIL), while the
    caller goes on reading logs; ``close`` waits for them."""

    def __init__(self, out: Path, prefix: str, rows_per_file: int) -> None:
        self.out, self.prefix, self.rows_per_file = Path(out), prefix, rows_per_file
        self._rows: dict[str, list] = {}
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._pending: list[Future] = []
        self.files = 0
        self.rows = 0

    def __len__(self) -> int:
        return len(next(iter(self._rows.values()), []))

    def append(self, row: dict) -> None:
        for key, value in row.items():
            self._rows.setdefault(key, []).append(value)
        self.rows += 1
        if len(self) >= self.rows_per_file:
            self.flush()

    def flush(self) -> None:
        """Hand the buffered rows to the writer thread as the next file."""
        if not len(self):
            return
        name = f"{self.prefix}-{self.files:05d}.parquet"
        self._pending.append(self._pool.submit(_write, self._rows, self.out, name))
        self.files += 1
        self._rows = {}

    def close(self) -> None:
        """Write what is buffered and wait until every file is on disk (re-raising a failed write)."""
        self.flush()
        for future in self._pending:
            future.result()
        self._pending = []
        self._pool.shutdown()


def _write(rows: dict[str, list], out: Path, name: str) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns, arrays = {}, []
    for key, values in rows.items():
        if isinstance(values[0], np.ndarray):  # a fixed-size list of float32 (an image), built without copies
            flat = np.stack(values).astype(np.float32, copy=False).reshape(len(values), -1)
            columns[key] = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])
            arrays.append(key)
        else:
            columns[key] = values
    table = pa.table(columns)
    tmp = out / f".{name}.tmp"
    # Dictionary encoding cannot shrink float images and costs most of the write time.
    pq.write_table(table, tmp, compression="zstd", use_dictionary=[k for k in columns if k not in arrays])
    tmp.replace(out / name)


def logged_episodes(sources: list[dict], progress: bool, desc: str, seen: dict[str, set[str]] | None = None,
                    limit: int | None = None, probe_labels: bool = False):
    """(source, episode) for every episode of the source logs in order (the first ``limit`` of them), depth
    images read; a progress bar (episodes read and per second) on stderr. ``seen`` gathers each object set's
    objects the episodes held (the card's ``object_sets``: what a model trained on the dataset has seen).
    With ``probe_labels`` the episodes come probe-labelled (``--probe-labels``): a relabelled step's source is
    "probe"."""
    from tqdm import tqdm

    from hybridgrasp.logs.format import DEPTH
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.logs.records import probe_labelled

    read = 0
    with tqdm(desc=desc, unit="episode", disable=not progress, mininterval=1.0) as bar:
        for source in sources:
            for episode in read_episodes(source["path"], images=(DEPTH,)):
                if limit is not None and read >= limit:
                    return
                read += 1
                bar.update()
                if seen is not None:
                    seen.setdefault(episode.object_set, set()).update(episode.objects)
                if probe_labels:
                    episode = probe_labelled(episode)
                yield source, holes_filled(episode)


def holes_filled(episode):
    """The episode with each depth image's holes (NaN: a depth sensor's, a reprojected view's) filled as the
    planners fill them before they plan (``sim.views.fill_holes``), so that a learner trains on what it will see;
    an episode without holes is returned as it is."""
    from dataclasses import replace

    import numpy as np

    from hybridgrasp.sim.views import fill_holes

    def holed(step) -> bool:
        return step.depth is not None and bool(np.isnan(step.depth).any())

    if not any(holed(s) for s in episode.steps):
        return episode
    return replace(episode, steps=tuple(replace(s, depth=fill_holes(s.depth)) if holed(s) else s
                                        for s in episode.steps))


def sources_of(logs) -> list[dict]:
    """Each source log's path or URL (globs expanded), content hash and size, for a dataset card."""
    import hashlib

    from hybridgrasp import storage
    from hybridgrasp.logs.reader import _check_magic

    out = []
    for path in storage.expand(logs):
        _check_magic(path)  # a wrong path or a foreign file is one line before anything is written
        h, size = hashlib.sha256(), 0
        with storage.open_binary(path) as f:
            for block in iter(lambda f=f: f.read(1 << 20), b""):
                h.update(block)
                size += len(block)
        out.append({"path": str(path), "sha256": h.hexdigest(), "bytes": size})
    return out


@contextlib.contextmanager
def new_dataset(out: Path, overwrite: bool):
    """A folder to build a dataset in, beside ``out``; on success it becomes ``out`` (an existing ``out`` is
    refused unless ``overwrite``: then it is renamed away and removed once the new one is in place), on failure
    it is removed, so nothing is mixed into an old dataset and nothing blocks the corrected rerun. A crash between
    the two renames leaves the old dataset as ``.NAME.replaced`` and the new as ``.NAME.building``, which the next
    run names."""
    import shutil

    out = Path(out)
    if out.is_file() or out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise UserError(f"--out {out} already holds a dataset: choose another --out, or pass --overwrite to replace it")
    building, replaced = out.parent / f".{out.name}.building", out.parent / f".{out.name}.replaced"
    if replaced.exists() and not out.exists():
        raise UserError(f"an interrupted --overwrite left the old dataset in {replaced} and the new one in {building}: "
                        f"rename the one to keep to {out}")
    shutil.rmtree(replaced, ignore_errors=True)  # the swap had finished: only its removal was cut short
    shutil.rmtree(building, ignore_errors=True)  # never a whole dataset: a build that was killed
    try:
        building.mkdir(parents=True)
    except (FileExistsError, NotADirectoryError):
        raise UserError(f"cannot create --out {out}: a parent of it is a file") from None
    try:
        yield building
    except BaseException:
        shutil.rmtree(building, ignore_errors=True)
        raise
    if out.exists():
        out.rename(replaced)
    building.rename(out)
    shutil.rmtree(replaced, ignore_errors=True)


def listed_files(directory: str | Path, pattern: str) -> list[str]:
    """The Parquet files of a dataset: those its ``dataset.json`` names (so a stray file is never read in), or
    for a card from before the list, every file matching ``pattern``."""
    import fnmatch
    import json

    from hybridgrasp import storage

    card = f"{str(directory).rstrip('/')}/dataset.json"
    try:
        with storage.open_binary(card) as f:
            names = json.loads(f.read()).get("file_names")
    except (OSError, ValueError, UserError):
        names = None
    if names is None:
        return storage.list_files(directory, pattern)
    return [f"{str(directory).rstrip('/')}/{n}" for n in names if fnmatch.fnmatch(n, pattern)]


def write_card(out: Path, card: dict, start: float, seen: dict[str, set[str]]) -> dict:
    """Write ``dataset.json`` beside the Parquet files (with ``object_sets``: the objects of each set the
    episodes read held); the card plus build time and episodes per second."""
    import json
    import time

    card = {**card, "object_sets": {k: sorted(v) for k, v in sorted(seen.items())},
            "file_names": sorted(p.name for p in Path(out).glob("*.parquet"))}
    (out / "dataset.json").write_text(json.dumps(card, indent=2) + "\n")
    elapsed = time.perf_counter() - start
    episodes = card["episodes_read"]
    return {**card, "seconds": elapsed, "episodes_per_second": episodes / elapsed if elapsed else float("nan")}


def probe_label_text(card: dict) -> str:
    """The summary's line on ``--probe-labels`` (nothing without it)."""
    n = card.get("probe_labelled")
    if n is None:
        return ""
    if n == 0:
        return "\n  --probe-labels relabelled nothing: no failed grasp in the logs had a probe that lifted an object"
    return f"\n  --probe-labels: {n} failed grasps relabelled with the first of their probes that lifted an object"
