"""The README's and docs/results.md's headline tables, from the final-seed ledger alone.

    python experiments/headline-tables/tables.py [docs/ledger.jsonl]

Each row: a method's final evaluations on one benchmark (its training runs, labelled METHOD-sN), GSR and DR (or
Table 1's success) as mean ± std over the runs (one run: its value, std over its seeds), and the ledger lines it
comes from.
"""

from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

BENCHMARKS = {("random-test", "pile"): "Clutter: random-test piles of 5 (held-out objects)",
              ("ycb", "pile"): "Clutter: YCB-8 piles of 5 (transfer)",
              ("ycb", "single"): "Table 1: single YCB-8 objects"}


def benchmark(protocol: dict) -> tuple[str, str]:
    objects = "ycb" if "ycb" in protocol["objects"] else protocol["objects"]
    return objects, protocol["layout"]


def family(label: str) -> str:
    head, _, tail = label.rpartition("-s")
    return head if head and tail.isdigit() else label


def cell(values: list[float], per_seed_std: float | None) -> str:
    if len(values) == 1:
        return f"{100 * values[0]:.1f}" + (f" ± {100 * per_seed_std:.1f}" if per_seed_std is not None else "")
    return f"{100 * statistics.mean(values):.1f} ± {100 * statistics.stdev(values):.1f}"


def tables(ledger: Path) -> str:
    rows = defaultdict(list)
    for number, line in enumerate(ledger.read_text().splitlines(), 1):
        if line.strip():
            entry = json.loads(line)
            rows[(benchmark(entry["protocol"]), family(entry["method"]))].append((number, entry))
    out = []
    for key, title in BENCHMARKS.items():
        methods = [(m, es) for (b, m), es in rows.items() if b == key]
        if not methods:
            continue
        clutter = key[1] != "single"
        out += [f"### {title}", "", "| method | runs | " + ("GSR % | DR % |" if clutter else "success % |")
                + " ledger |", "| --- | --- | " + ("--- | --- |" if clutter else "--- |") + " --- |"]
        for method, entries in sorted(methods, key=lambda me: -_mean(me[1], clutter)):
            metrics = ("gsr", "dr") if clutter else ("success",)
            cells = []
            for k in metrics:
                values = [e["results"][k]["mean"] for _, e in entries]
                cells.append(cell(values, entries[0][1]["results"][k]["std"] if len(values) == 1 else None))
            lines = ", ".join(f"[{n}](docs/ledger.jsonl#L{n})" for n, _ in entries)
            out.append(f"| {method} | {len(entries)} | " + " | ".join(cells) + f" | {lines} |")
        out.append("")
    return "\n".join(out)


def _mean(entries, clutter: bool) -> float:
    return statistics.mean(e["results"]["gsr" if clutter else "success"]["mean"] for _, e in entries)


if __name__ == "__main__":
    print(tables(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/ledger.jsonl")))
