"""``hybridgrasp bench dataset``: episodes per second of building a GGCNN set (or H-PG batches) from MCAP."""

from __future__ import annotations

import statistics
import tempfile
from dataclasses import dataclass
from pathlib import Path

from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int


@dataclass(frozen=True)
class BenchDatasetConfig(Validated):
    """Time `dataset ggcnn` (or `dataset pg`) on given logs, median of several builds into a scratch folder."""

    logs: Positional[tuple[Path, ...]]
    """MCAP logs to build from."""
    kind: str = "ggcnn"
    """ggcnn or pg."""
    repeats: int = 3
    """Timed builds; the median is reported (one untimed build first warms imports and caches)."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.logs:
            raise ValueError("logs must name at least one MCAP file")
        if self.kind not in ("ggcnn", "pg"):
            raise ValueError(f"kind must be ggcnn or pg, got {self.kind!r}")
        require_int("repeats", self.repeats, 1)


def bench_dataset(cfg: BenchDatasetConfig) -> dict:
    from hybridgrasp.datasets.ggcnn import GGCNNDatasetConfig, build_ggcnn_dataset
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset

    rates = []
    for k in range(cfg.repeats + 1):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "data"
            if cfg.kind == "ggcnn":
                card = build_ggcnn_dataset(GGCNNDatasetConfig(logs=cfg.logs, out=out, progress=False))
            else:
                card = build_pg_dataset(PGDatasetConfig(logs=cfg.logs, out=out, progress=False))
        if k:
            rates.append(card["episodes_per_second"])
    return {"benchmark": "dataset", "kind": cfg.kind, "episodes": card["episodes_read"],
            "episodes_per_second": statistics.median(rates), "runs": rates}


def run(cfg: BenchDatasetConfig) -> tuple[dict, str]:
    r = bench_dataset(cfg)
    return r, (f"bench dataset {r['kind']}: {r['episodes']} episodes, {r['episodes_per_second']:.0f} episodes/s "
               f"(median of {len(r['runs'])})")
