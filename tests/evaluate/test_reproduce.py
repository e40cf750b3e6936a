"""`reproduce` end to end at a tiny scale: every stage, the report, and a rerun that redoes nothing."""

import json

import pytest

from hybridgrasp.evaluate import reproduce as rp
from hybridgrasp.evaluate.stage import log_outcomes

pytestmark = pytest.mark.slow  # whole pipelines, end to end

TINY = rp.Scale(image_size=32, collect_episodes=16, max_successes=7000, ggcnn_epochs=1, pg_iterations=2,
                pg_batch=2, eval_every=1, eval_episodes=2, trials=(3,), seeds=1, shows="A TINY SCALE, PLUMBING ONLY.")


def test_each_scale_says_what_it_shows_and_quick_uses_the_recommended_recipe():
    assert rp.ReproduceConfig(scale="quick").recipe == "ours"
    assert rp.ReproduceConfig(scale="smoke").recipe == rp.ReproduceConfig(scale="paper").recipe == "paper"
    assert rp.ReproduceConfig(scale="quick", recipe="paper").recipe == "paper"
    from hybridgrasp.errors import UserError
    from hybridgrasp.sim import SceneConfig, SimConfig

    pile = SimConfig(scene=SceneConfig(layout="pile"))
    assert rp.ReproduceConfig(scale="quick", sim=pile).recipe == "clutter"  # ours, for clutter rounds
    assert rp.ReproduceConfig(scale="paper", sim=pile).recipe == "paper"
    with pytest.raises(UserError, match="--recipe clutter is for clutter rounds"):
        rp.ReproduceConfig(scale="quick", recipe="clutter")
    with pytest.raises(UserError, match="--teacher search is for clutter rounds"):
        rp.ReproduceConfig(scale="quick", teacher="search")
    with pytest.raises(ValueError, match="teacher"):
        rp.ReproduceConfig(scale="quick", teacher="oracle", sim=pile)
    with pytest.raises(ValueError, match="pile and packed rounds"):
        rp.ReproduceConfig(scale="quick", avoid_retries=True)
    assert all(scale.shows for scale in rp.SCALES.values())
    quick = rp.SCALES["quick"]
    assert quick.image_size == 128 and quick.trials == (100,)  # n = 100 per method, the paper's image size
    from hybridgrasp.train.equi import LEARNER, RECIPES, TrainEquiConfig

    learners = {name: rp.ReproduceConfig(scale=name, sim=pile).sizes() for name in rp.SCALES}
    paper = learners["paper"]
    assert paper.equi_recipe == LEARNER and paper.equi_grasps == TrainEquiConfig().grasps  # the shipped run's
    assert learners["quick"].equi_recipe == "equi"  # 500 grasps: the average would still lag the online weights
    assert all(s.equi_recipe in RECIPES and s.equi_grasps > 0 for s in learners.values())


def test_tiny_reproduction_runs_every_stage_and_reports(tmp_path, monkeypatch):
    monkeypatch.setitem(rp.SCALES, "smoke", TINY)
    cfg = rp.ReproduceConfig(out=tmp_path / "r", workers=1, progress=False)
    result = rp.reproduce(cfg)
    out = tmp_path / "r"
    report = (out / "REPORT.md").read_text()
    for name in ("Heuristic", "GGCNN", "Vanilla-PG", "H-PG", "random", "oracle", "is not beside these",
                 "**What this scale shows.** A TINY SCALE, PLUMBING ONLY."):
        assert name in report
    assert "36.40 ± 7.12" not in report  # the paper's YCB numbers are not set beside the built-in objects
    threads = json.loads((out / "hpg" / "config.json").read_text())["threads"]
    assert f"training threads: {threads}" in report  # the weights depend on it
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


def test_our_recipe_pretrains_on_the_log_and_branches_vanilla_pg(tmp_path, monkeypatch):
    import json
    from dataclasses import replace

    from hybridgrasp.errors import UserError
    from hybridgrasp.train.run import read_metrics

    monkeypatch.setitem(rp.SCALES, "smoke", replace(TINY, pretrain_batch=4))
    out = tmp_path / "r"
    cfg = rp.ReproduceConfig(out=out, recipe="ours", workers=1, progress=False)
    result = rp.reproduce(cfg)
    assert result["recipe"] == "ours"
    assert len(list(out.glob("*.done.json"))) == 7  # the pg-data stage besides the six
    from hybridgrasp.train.recipes import RECIPES

    hpg = json.loads((out / "hpg" / "train_config.json").read_text())
    assert hpg["recipe"] == "ours"
    for key, value in RECIPES["ours"].settings:  # the scale sets the sizes; the recipe everything else
        if key not in ("iterations", "eval_every", "eval_episodes", "pretrain_batch"):
            assert hpg[key] == value, key
    assert hpg["pretrain_batches"] == str(out / "pg-data") and hpg["pretrain_batch"] == 4
    vpg = json.loads((out / "vpg" / "train_config.json").read_text())
    assert vpg["branch_from"] == str(out / "hpg") and vpg["recipe"] == "ours" and "switch_fraction" not in vpg
    # Iteration 0 (the first phase: round(0.6 * 2) = 1 iteration, offline) is shared; then they part.
    h, v = read_metrics(out / "hpg"), read_metrics(out / "vpg")
    assert len(h) == len(v) == 2 and h[0] == v[0] and h[1]["phase"] != v[1]["phase"]
    report = (out / "REPORT.md").read_text()
    assert "--recipe ours" in report and "first 1 iterations offline on the heuristic log, 4 rows each" in report
    with pytest.raises(UserError, match="recipe"):  # the finished stages are the other recipe's
        rp.reproduce(replace(cfg, recipe="paper"))


def test_the_table_sets_the_papers_numbers_beside_ours_only_when_asked():
    methods = ("heuristic", "ggcnn", "vpg", "hpg", "random", "oracle")
    evaluated = {"cells": [{"method": m, "n": 3, "mean": 0.5, "std": 0.1} for m in methods]}
    beside, alone = rp._table_lines(evaluated, TINY, True), rp._table_lines(evaluated, TINY, False)
    assert beside[0] == "| method | ours n=3 | paper n=50 | paper n=100 |" and alone[0] == "| method | ours n=3 |"
    assert "| Heuristic | 50.00 ± 10.00 | 36.40 ± 7.12 | 36.67 ± 8.49 |" in beside
    assert "| Heuristic | 50.00 ± 10.00 |" in alone


def test_a_clutter_reproduction_trains_on_one_side_of_the_split_and_reports_gsr_and_dr_on_the_other(
        tmp_path, monkeypatch):
    """With the look-ahead as the teacher: every learner's data is its rounds, and it is a row of the table."""
    import json
    from dataclasses import replace

    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.logs.records import clutter_metrics
    from hybridgrasp.sim import SceneConfig, SimConfig

    assert rp.held_out("random-train") == "random-test" and rp.held_out("/d/ycb:train") == "/d/ycb:test"
    assert rp.held_out("builtin") == "builtin" and rp.held_out("/d/ycb") == "/d/ycb"
    monkeypatch.setitem(rp.SCALES, "smoke", replace(TINY, pretrain_batch=4))
    monkeypatch.setitem(rp.CLUTTER_SIZES, "smoke", {"collect_episodes": 4, "pg_iterations": 3, "pretrain_iterations": 2,
                                                    "pg_batch": 1, "eval_episodes": 1, "trials": (2,), "seeds": 1})
    out = tmp_path / "r"
    pile = SimConfig(scene=SceneConfig(layout="pile", num_objects=3))
    cfg = rp.ReproduceConfig(out=out, recipe="clutter", teacher="search", objects="random-train", workers=1,
                             avoid_retries=True, progress=False, sim=pile)
    assert cfg.test_objects == "random-test" and cfg.sizes().collect_episodes == 4
    result = rp.reproduce(cfg)
    taught = list(read_episodes(out / "search.mcap", images=False))
    assert len(taught) == 4 and not (out / "heuristic.mcap").exists()
    assert any(s.tried for e in taught for s in e.steps)  # the look-ahead's rounds, with what it tried
    for data in ("ggcnn-data", "pg-data"):
        assert [src["path"] for src in json.loads((out / data / "dataset.json").read_text())["sources"]] == [
            str(out / "search.mcap")]
    hpg = json.loads((out / "hpg" / "train_config.json").read_text())
    assert hpg["objects"] == "random-train" and hpg["sim"]["scene"]["layout"] == "pile"
    assert hpg["recipe"] == "clutter" and hpg["trust_kl"] == 10.0 and hpg["frozen_gamma"] == 0.0
    # the clutter scale sets the first phase's length: 2 offline iterations of 3, then one online, held, whose
    # round the last iteration's KL step learns from
    from hybridgrasp.train.run import read_metrics
    from hybridgrasp.train.schedule import FROZEN, PRETRAIN

    rows = read_metrics(out / "hpg")
    assert [m["phase"] for m in rows] == [PRETRAIN, PRETRAIN, FROZEN]
    # (one round of one rollout: its advantages, less their own mean per attempt number, may all be 0: no step)
    assert rows[-1]["trust_batches"] == 1 and rows[-1]["trust_reached_kl"] in (0.0, pytest.approx(10.0, rel=1e-3))
    vpg = json.loads((out / "vpg" / "train_config.json").read_text())
    assert vpg["recipe"] == "clutter" and "trust_kl" not in vpg and vpg["branch_from"] == str(out / "hpg")
    evaluated = json.loads((out / "evaluate" / "evaluate_config.json").read_text())
    assert evaluated["objects"] == "random-test" and evaluated["allow_seen_objects"] is False
    assert evaluated["avoid_retries"] is True  # the evaluation's protocol; training is the same either way
    assert "highest" in evaluated["policy"] and "search" in evaluated["policy"]
    report = (out / "REPORT.md").read_text()
    assert "evaluated on `random-test`: objects no method learnt from (held out)" in report
    assert "| H-PG |" in report and "| highest point |" in report and "| search (privileged look-ahead) |" in report
    assert "--teacher search" in report and "learnt from the rounds of `search`" in report
    assert "--sim.scene.layout pile --avoid-retries" in report and "(`--avoid-retries`)" in report
    assert "4 search rounds" in report and "offline on the search log" in report
    assert "first 2 iterations offline" in report and "--switch-fraction" not in report
    assert "the clutter recipe (docs/hpg.md)" in report and "--trust-kl 10.0, --frozen-gamma 0.0." in report
    assert "--batch" not in report  # the scale sets the batch
    assert (out / "figure5.png").stat().st_size > 5_000 and (out / "figure3.png").stat().st_size > 5_000
    assert rp.strip_methods(cfg) == ("search", "heuristic", "ggcnn", "vpg", "hpg")  # the strip shows the teacher too
    assert rp.strip_methods(replace(cfg, teacher="heuristic")) == ("heuristic", "ggcnn", "vpg", "hpg")
    # one cell, recomputed from its log
    from hybridgrasp.evaluate.stage import EvaluateConfig

    seed = EvaluateConfig(trials=(2,), seeds=1).seed_values(2)[0]
    rounds = list(read_episodes(out / "evaluate" / "logs" / f"heuristic-n2-seed{seed}.mcap", images=False))
    assert all(e.layout == "pile" and e.placed == 3 for e in rounds)
    cell = result["table"]["heuristic n=2"]
    assert (cell["mean"], cell["dr"]) == pytest.approx((clutter_metrics(rounds)["gsr"], clutter_metrics(rounds)["dr"]))
