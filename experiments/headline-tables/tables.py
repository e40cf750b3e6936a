"""The README's and docs/results.md's headline tables, from the final-seed ledger alone.

    python experiments/headline-tables/tables.py [docs/ledger.jsonl]            (docs/results.md's, links from docs/)
    python experiments/headline-tables/tables.py [docs/ledger.jsonl] --readme   (the README's, links from the root)
    python experiments/headline-tables/tables.py --write                        (both, into the two documents)

--write replaces what lies between the lines `<!-- tables -->` and `<!-- /tables -->` of README.md and
docs/results.md with their tables, so the documents never hold a number the ledger does not.

The README shows the learner once, as the planner a user runs (README_NAMES); docs/results.md every row, the
learner's earlier configurations included (README_HIDES).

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


README_NAMES = {"polyak2000": "equi (2000 grasps)"}
"""The learner as `train equi` trains it by default (averaged weights, 2000 own grasps)."""
README_HIDES = {"polyak", "equi"}
"""Its earlier configurations: 1500 grasps, with averaged (``polyak``) or online (``equi``) weights."""


def benchmark(protocol: dict) -> tuple[str, str]:
    objects = "ycb" if "ycb" in protocol["objects"] else protocol["objects"]
    return objects, protocol["layout"]


def _key(entry: dict) -> tuple:
    """Table 1 keeps its two columns (n = 50, 100 grasps a seed) apart: they are two evaluations of one run."""
    protocol = entry["protocol"]
    n = protocol["per_seed"] if protocol["layout"] == "single" else None
    return benchmark(protocol), family(entry["method"]), n


def family(label: str) -> str:
    head, _, tail = label.rpartition("-s")
    return head if head and tail.isdigit() else label


def cell(values: list[float], per_seed_std: float | None) -> str:
    if len(values) == 1:
        return f"{100 * values[0]:.1f}" + (f" ± {100 * per_seed_std:.1f}" if per_seed_std is not None else "")
    return f"{100 * statistics.mean(values):.1f} ± {100 * statistics.stdev(values):.1f}"


def tables(ledger: Path, link: str = "ledger.jsonl") -> str:
    rows = defaultdict(list)
    for number, line in enumerate(ledger.read_text().splitlines(), 1):
        if line.strip():
            entry = json.loads(line)
            rows[_key(entry)].append((number, entry))
    out = []
    for key, title in BENCHMARKS.items():
        clutter = key[1] != "single"
        for n in (None,) if clutter else (50, 100):
            methods = [(m, es) for (b, m, k), es in rows.items() if b == key and k == n]
            if not methods:
                continue
            heading = title if clutter else f"{title}, n = {n} grasps a seed"
            out += [f"## {heading}", "", "| method | runs | " + ("GSR % | DR % |" if clutter else "success % |")
                    + " ledger |", "| --- | --- | " + ("--- | --- |" if clutter else "--- |") + " --- |"]
            out += _rows(methods, clutter, link) + [""]
    return "\n".join(out)


def _rows(methods, clutter: bool, link: str) -> list[str]:
    out = []
    for method, entries in sorted(methods, key=lambda me: -_mean(me[1], clutter)):
        metrics = ("gsr", "dr") if clutter else ("success",)
        cells = []
        for k in metrics:
            values = [e["results"][k]["mean"] for _, e in entries]
            cells.append(cell(values, entries[0][1]["results"][k]["std"] if len(values) == 1 else None))
        lines = ", ".join(f"[{n}]({link}#L{n})" for n, _ in entries)
        out.append(f"| {method} | {len(entries)} | " + " | ".join(cells) + f" | {lines} |")
    return out


def _mean(entries, clutter: bool) -> float:
    return statistics.mean(e["results"]["gsr" if clutter else "success"]["mean"] for _, e in entries)


def readme(ledger: Path, link: str = "docs/ledger.jsonl") -> str:
    """The README's two tables: clutter (random-test and YCB-8 piles side by side) and Table 1 (n = 100)."""
    rows = defaultdict(list)
    for number, line in enumerate(ledger.read_text().splitlines(), 1):
        if line.strip():
            entry = json.loads(line)
            if entry["protocol"]["layout"] == "single" and entry["protocol"]["per_seed"] != 100:
                continue
            method = family(entry["method"])
            if method not in README_HIDES:
                rows[(benchmark(entry["protocol"]), method)].append((number, entry))

    def fmt(key, method, metric):
        entries = rows.get((key, method))
        if not entries:
            return "–"
        values = [e["results"][metric]["mean"] for _, e in entries]
        return cell(values, entries[0][1]["results"][metric]["std"] if len(values) == 1 else None)

    def links(method, keys):
        found = [n for k in keys for n, _ in rows.get((k, method), [])]
        return ", ".join(f"[{n}]({link}#L{n})" for n in found)

    pile, ycb, single = ("random-test", "pile"), ("ycb", "pile"), ("ycb", "single")
    clutter = sorted({m for (k, m) in rows if k in (pile, ycb)},
                     key=lambda m: -_mean(rows.get((pile, m), rows.get((ycb, m))), True))
    out = ["| planner | runs | random-test piles GSR | DR | YCB-8 piles GSR | DR | ledger |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for m in clutter:
        runs = max(len(rows.get((pile, m), [])), len(rows.get((ycb, m), [])))
        name = README_NAMES.get(m, m)
        out.append(f"| {name} | {runs} | {fmt(pile, m, 'gsr')} | {fmt(pile, m, 'dr')} | {fmt(ycb, m, 'gsr')} | "
                   f"{fmt(ycb, m, 'dr')} | {links(m, (pile, ycb))} |")
    out += ["", "| planner | runs | single YCB-8 objects, success % (n = 100) | ledger |", "| --- | --- | --- | --- |"]
    for m in sorted({m for (k, m) in rows if k == single}, key=lambda m: -_mean(rows[(single, m)], False)):
        name = README_NAMES.get(m, m)
        out.append(f"| {name} | {len(rows[(single, m)])} | {fmt(single, m, 'success')} | {links(m, (single,))} |")
    return "\n".join(out)


def write_between_markers(document: Path, text: str) -> None:
    start, end = "<!-- tables -->", "<!-- /tables -->"
    old = document.read_text()
    if old.count(start) != 1 or old.count(end) != 1 or old.index(start) > old.index(end):
        raise SystemExit(f"{document}: needs one line {start} and, after it, one line {end}")
    head, rest = old.split(start)
    document.write_text(f"{head}{start}\n{text.strip()}\n{end}{rest.split(end, 1)[1]}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    ledger = Path(args[0] if args else "docs/ledger.jsonl")
    if "--write" in sys.argv:
        write_between_markers(Path("README.md"), readme(ledger))
        write_between_markers(Path("docs/results.md"), tables(ledger))
    else:
        print(readme(ledger) if "--readme" in sys.argv else tables(ledger))
