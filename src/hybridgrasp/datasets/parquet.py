"""Rows buffered and written as numbered Parquet files, each closed on its own (a kill leaves whole files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class ShardWriter:
    """``<prefix>-00000.parquet``, ``<prefix>-00001.parquet``, ...; array values become list<float32> columns."""

    def __init__(self, out: Path, prefix: str, rows_per_file: int) -> None:
        self.out, self.prefix, self.rows_per_file = Path(out), prefix, rows_per_file
        self._rows: dict[str, list] = {}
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
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not len(self):
            return
        table = pa.table({k: (pa.array(v, type=pa.list_(pa.float32())) if isinstance(v[0], np.ndarray) else v)
                          for k, v in self._rows.items()})
        name = f"{self.prefix}-{self.files:05d}.parquet"
        tmp = self.out / f".{name}.tmp"
        pq.write_table(table, tmp, compression="zstd")
        tmp.replace(self.out / name)
        self.files += 1
        self._rows = {}
