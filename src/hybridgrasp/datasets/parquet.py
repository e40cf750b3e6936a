"""Rows buffered and written as numbered Parquet files, each closed on its own (a kill leaves whole files)."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int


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
                yield source, episode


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


def write_card(out: Path, card: dict, start: float, seen: dict[str, set[str]]) -> dict:
    """Write ``dataset.json`` beside the Parquet files (with ``object_sets``: the objects of each set the
    episodes read held); the card plus build time and episodes per second."""
    import json
    import time

    card = {**card, "object_sets": {k: sorted(v) for k, v in sorted(seen.items())}}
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
