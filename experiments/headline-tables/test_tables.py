"""The headline tables are the ledger's numbers: runs of one method pooled as mean ± std, each row linked to its
ledger lines."""

import json

from tables import readme, tables


def test_the_tables_pool_a_methods_runs_and_link_their_ledger_lines(tmp_path):
    def entry(method, objects, layout, **results):
        return {"method": method, "policy": method.split("-")[0], "digest": method, "results": results,
                "protocol": {"objects": objects, "layout": layout, "per_seed": 100, "seeds": [7100000]}}

    lines = [entry("heuristic", "random-test", "pile", gsr={"mean": 0.7, "std": 0.01}, dr={"mean": 0.72, "std": 0.02}),
             entry("equi-s0", "random-test", "pile", gsr={"mean": 0.85, "std": 0.0}, dr={"mean": 0.9, "std": 0.0}),
             entry("equi-s1", "random-test", "pile", gsr={"mean": 0.83, "std": 0.0}, dr={"mean": 0.88, "std": 0.0}),
             entry("equi-s0", "/x/ycb", "single", success={"mean": 0.8, "std": 0.03}),
             entry("polyak2000-s0", "/x/ycb", "single", success={"mean": 0.9, "std": 0.02})]
    ledger = tmp_path / "ledger.jsonl"
    ledger.write_text("".join(json.dumps(e) + "\n" for e in lines))
    text = tables(ledger, link="docs/ledger.jsonl")
    assert "| equi | 2 | 84.0 ± 1.4 | 89.0 ± 1.4 | [2](docs/ledger.jsonl#L2), [3](docs/ledger.jsonl#L3) |" in text
    assert "| heuristic | 1 | 70.0 ± 1.0 | 72.0 ± 2.0 | [1](docs/ledger.jsonl#L1) |" in text  # one run: its seeds' std
    assert text.index("| equi |") < text.index("| heuristic |")  # best first
    assert "| polyak2000 | 1 | 90.0 ± 2.0 | [5](ledger.jsonl#L5) |" in tables(ledger)
    short = readme(ledger)  # the learner once, by the planner's name; its earlier configurations only in results
    assert "| equi (2000 grasps) | 1 | 90.0 ± 2.0 | [5](docs/ledger.jsonl#L5) |" in short
    assert "| equi |" not in short and "[4]" not in short and "| heuristic | 1 | 70.0 ± 1.0 |" in short


def test_write_replaces_only_what_lies_between_the_markers(tmp_path):
    from tables import write_between_markers

    doc = tmp_path / "doc.md"
    doc.write_text("# Title\n\n<!-- tables -->\nold table\n<!-- /tables -->\n\nafter\n")
    write_between_markers(doc, "| new |\n")
    assert doc.read_text() == "# Title\n\n<!-- tables -->\n| new |\n<!-- /tables -->\n\nafter\n"
    doc.write_text("no markers\n")
    try:
        write_between_markers(doc, "x")
    except SystemExit as exc:
        assert "needs one line" in str(exc)
    else:
        raise AssertionError("a document without the markers was written")
    assert doc.read_text() == "no markers\n"
