"""`reproduce` end to end at a tiny scale: every stage, the report, and a rerun that redoes nothing."""

import pytest

from hybridgrasp.evaluate import reproduce as rp
from hybridgrasp.evaluate.stage import log_outcomes

TINY = rp.Scale(image_size=32, collect_episodes=16, max_successes=7000, ggcnn_epochs=1, pg_iterations=2,
                pg_batch=2, eval_every=1, eval_episodes=2, trials=(3,), seeds=1)


def test_tiny_reproduction_runs_every_stage_and_reports(tmp_path, monkeypatch):
    monkeypatch.setitem(rp.SCALES, "smoke", TINY)
    cfg = rp.ReproduceConfig(out=tmp_path / "r", workers=1, progress=False)
    result = rp.reproduce(cfg)
    out = tmp_path / "r"
    report = (out / "REPORT.md").read_text()
    for name in ("Heuristic", "GGCNN", "Vanilla-PG", "H-PG", "random", "oracle", "36.40 ± 7.12"):
        assert name in report
    for fig in ("figure3.png", "figure4.png", "figure5.png"):
        assert (out / fig).stat().st_size > 5_000
    # One cell of the report, recomputed from its MCAP log.
    cell = result["table"]["oracle n=3"]
    from hybridgrasp.evaluate.stage import EvaluateConfig

    base = EvaluateConfig(trials=(3,), seeds=1).seed_values(3)[0]
    outcomes = log_outcomes(out / "evaluate" / "logs" / f"oracle-n3-seed{base}.mcap")
    assert cell["mean"] == pytest.approx(sum(ok for _, ok in outcomes) / len(outcomes))
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("*.done.json")}
    assert len(stamps) == 6
    rp.reproduce(cfg)  # rerun: finished stages are kept, not redone
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.done.json")} == stamps
