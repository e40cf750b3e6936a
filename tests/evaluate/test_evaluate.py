"""The Table 1 protocol at CI size: layout, numbers recomputed from the logs, seeds, rerun."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate, log_outcomes, parse_method
from hybridgrasp.evaluate.stats import mcnemar_exact, mean_std, wilson
from hybridgrasp.sim import SceneConfig, SimConfig

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.mark.slow
def test_stats_by_hand():
    assert mean_std([0.2, 0.4]) == pytest.approx((0.3, 0.1))
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)


def test_exact_mcnemar_by_hand():
    assert mcnemar_exact(3, 0) == pytest.approx(2 / 8)  # three fair coins all one way, either way
    assert mcnemar_exact(1, 4) == pytest.approx(2 * 6 / 32)  # P(X <= 1) for X ~ Bin(5, 1/2), doubled
    assert mcnemar_exact(5, 5) == 1.0 and mcnemar_exact(0, 0) == 1.0


def test_method_parsing():
    m = parse_method("ggcnn=runs/g")
    assert (m.label, m.policy, str(m.checkpoint)) == ("ggcnn", "ggcnn", "runs/g")
    assert parse_method("mine:hpg=runs/h").label == "mine"
    assert parse_method("heuristic").checkpoint is None


@pytest.mark.slow
def test_table_cells_are_the_logs_numbers_and_rerun_keeps_them(tmp_path):
    cfg = EvaluateConfig(policy=("heuristic", "random"), trials=(3, 4), seeds=2, out=tmp_path / "ev",
                         progress=False, sim=SMALL)
    results = evaluate(cfg)
    assert len(results["cells"]) == 4
    cell = next(c for c in results["cells"] if c["method"] == "heuristic" and c["n"] == 4)
    rates = []
    for seed in cell["seeds"]:
        outcomes = log_outcomes(tmp_path / "ev" / "logs" / f"heuristic-n4-seed{seed}.mcap")
        assert len(outcomes) == 4
        rates.append(sum(ok for _, ok in outcomes) / 4)
    assert cell["per_seed"] == rates and cell["mean"] == pytest.approx(sum(rates) / 2)
    table = (tmp_path / "ev" / "table.md").read_text()
    assert "| heuristic |" in table and "n=3" in table and "95 % CI" in table
    assert set(cfg.seed_values(3)).isdisjoint(cfg.seed_values(4))
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "ev" / "logs").iterdir()}
    again = evaluate(cfg)  # finished logs are kept, not redone
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "ev" / "logs").iterdir()} == stamp
    assert json.dumps(again["cells"]) == json.dumps(results["cells"])


def test_evaluation_seeds_used_in_training_are_refused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "train_config.json").write_text(json.dumps({"seed": 20_000 + 3000, "eval_seed": 7}))
    cfg = EvaluateConfig(policy=(f"hpg={run}",), trials=(3,), seeds=1, out=tmp_path / "ev", progress=False, sim=SMALL,
                         allow_seen_objects=True)
    with pytest.raises(UserError, match="used to train"):
        evaluate(cfg)
    # ... also when the seed is that of a log behind the batches its first phase read (--pretrain-batches)
    from hybridgrasp.collect.stage import CollectConfig, collect

    collect(CollectConfig(out=tmp_path / "h.mcap", episodes=1, seed=20_000 + 3000, progress=False, sim=SMALL))
    (tmp_path / "pg").mkdir()
    (tmp_path / "pg" / "dataset.json").write_text(json.dumps({"sources": [{"path": str(tmp_path / "h.mcap")}]}))
    pretrained = {"seed": 5, "eval_seed": 7, "pretrain_batches": str(tmp_path / "pg")}
    (run / "train_config.json").write_text(json.dumps(pretrained))
    with pytest.raises(UserError, match="used to train"):
        evaluate(cfg)


@pytest.mark.slow
def test_paired_comparison_counts_the_scenes_only_one_method_won(tmp_path):
    from hybridgrasp.cli import main
    from hybridgrasp.evaluate.paired import compare, read_outcomes

    cfg = EvaluateConfig(policy=("heuristic", "random"), trials=(4,), seeds=2, out=tmp_path / "ev", progress=False,
                         sim=SMALL)
    evaluate(cfg)
    a, b = (read_outcomes(f"{tmp_path / 'ev'}:{label}", 4) for label in ("heuristic", "random"))
    result = compare(a, b)["objects"]["all"]
    logs = {label: [ok for seed in cfg.seed_values(4)
                    for _, ok in log_outcomes(tmp_path / "ev" / "logs" / f"{label}-n4-seed{seed}.mcap")]
            for label in ("heuristic", "random")}
    pairs = list(zip(logs["heuristic"], logs["random"], strict=True))  # the same scenes, in the same order
    assert result["grasps"] == 8
    assert result["only_a"] == sum(x and not y for x, y in pairs)
    assert result["only_b"] == sum(y and not x for x, y in pairs)
    assert result["p"] == mcnemar_exact(result["only_a"], result["only_b"])
    # with random as A, how far its grasps were from the heuristic's on the scenes only the heuristic won
    flipped = compare(b, a)["objects"]["all"]
    apart = [(math.hypot(ga.u - gb.u, ga.v - gb.v), math.degrees(abs((ga.angle - gb.angle + math.pi / 2) % math.pi
                                                                     - math.pi / 2)))
             for key, (_, ok_b, gb) in b.grasps.items() for _, ok_a, ga in [a.grasps[key]] if ok_a and not ok_b]
    assert flipped["only_b"] == len(apart) > 0
    assert [flipped["only_b_pixels"], flipped["only_b_degrees"]] == pytest.approx(np.median(apart, axis=0).tolist())
    with pytest.raises(UserError, match="name one"):
        read_outcomes(str(tmp_path / "ev"), 4)
    assert main(["evaluate", "paired", str(tmp_path / "nothing"), f"{tmp_path / 'ev'}:random"]) == 2
    both = [f"{tmp_path / 'ev'}:heuristic", f"{tmp_path / 'ev'}:random"]
    assert main(["evaluate", "paired", *both, "--trials", "4"]) == 0
    assert main(["evaluate", "paired", *both]) == 2  # no n=100 column
    # the same pair twice pools to itself: the mean difference is the difference of the success rates
    from hybridgrasp.evaluate.paired import PairedConfig, run

    twice, text = run(PairedConfig((*both, *both), trials=4))
    once = compare(a, b)["objects"]
    assert [p["objects"] for p in twice["pairs"]] == [once, once]
    assert twice["pooled"]["success"]["mean_difference"] == pytest.approx(once["all"]["a"] - once["all"]["b"])
    assert twice["pooled"]["scenes"] == 8 and "pooled over 2 pairs" in text
    # the outcomes files evaluate writes are enough, once the logs are gone; a damaged one is refused in a line
    kept = tmp_path / "kept"
    shutil.copytree(tmp_path / "ev" / "outcomes", kept / "outcomes")
    again = compare(*(read_outcomes(f"{kept}:{label}", 4) for label in ("heuristic", "random")))["objects"]
    assert again == compare(a, b)["objects"] and again["all"]["grasps"] == 8
    (kept / "outcomes" / "random-n4.json").write_text('{"format": "hybridgrasp-outcomes/1", "grasps": [[1, 2]]}')
    assert main(["evaluate", "paired", f"{kept}:heuristic", f"{kept}:random", "--trials", "4"]) == 2


@pytest.mark.slow
def test_clutter_evaluation_reports_gsr_and_dr_recomputed_from_its_logs(tmp_path):
    """`evaluate --sim.scene.layout pile`: rounds per seed, GSR and DR as mean ± std over seeds, each seed's
    figure the one its log gives; the table says so."""
    from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate
    from hybridgrasp.logs import read_episodes
    from hybridgrasp.logs.records import clutter_metrics
    from hybridgrasp.sim import SceneConfig, SimConfig

    sim = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=3))
    assert EvaluateConfig(sim=sim).trials == (100,)
    cfg = EvaluateConfig(policy=("heuristic", "random"), trials=(2,), seeds=2, out=tmp_path / "e", progress=False,
                         sim=sim)
    result = evaluate(cfg)
    cell = result["cells"][0]
    by_seed = [clutter_metrics(read_episodes(tmp_path / "e" / "logs" / f"heuristic-n2-seed{s}.mcap"))
               for s in cfg.seed_values(2)]
    assert cell["clutter"]["gsr"]["per_seed"] == [m["gsr"] for m in by_seed]
    assert cell["clutter"]["dr"]["per_seed"] == [m["dr"] for m in by_seed]
    assert cell["clutter"]["rounds"] == 4 and cell["clutter"]["placed"] == sum(m["placed"] for m in by_seed)
    assert "| heuristic | 2 |" in result["table_markdown"] and "GSR" in result["table_markdown"]
    c = cell["clutter"]
    first, second = (m["by_attempt"] for m in by_seed)
    assert c["by_attempt"] == [[a[0] + b[0], a[1] + b[1]] for a, b in zip(first, second, strict=True)]
    assert sum(t for _, t in c["by_attempt"]) == c["attempts"]
    assert c["after_failure"] + c["after_success"] == c["attempts"] - c["rounds"]
    wins, tries = c["by_attempt"][0]
    assert f"| heuristic | 2 | {100 * wins / tries:.1f} ({wins} / {tries}) |" in result["table_markdown"]
    objects = cell["clutter"]["per_object"]
    assert sum(r["placed"] for r in objects.values()) == cell["clutter"]["placed"]
    assert sum(r["attempts"] for r in objects.values()) == cell["clutter"]["attempts"]
    header = (tmp_path / "e" / "table.csv").read_text().splitlines()[0]
    assert header.startswith("method,policy,rounds_per_seed,gsr_mean") and "dr_seed_1" in header
    # evaluate paired on clutter logs goes round by round
    from hybridgrasp.evaluate.paired import PairedConfig, run

    paired, text = run(PairedConfig((f"{tmp_path / 'e'}:heuristic", f"{tmp_path / 'e'}:random"), trials=2))
    assert paired["rounds"] == 4 and paired["a_more"] + paired["b_more"] + paired["ties"] == 4
    c = cell["clutter"]
    assert "Wilcoxon" in text and paired["a"]["dr"] == pytest.approx(c["cleared"] / c["placed"])
    shutil.rmtree(tmp_path / "e" / "logs")  # its outcomes files pair the same rounds without the logs
    assert run(PairedConfig((f"{tmp_path / 'e'}:heuristic", f"{tmp_path / 'e'}:random"), trials=2))[0] == paired


def test_a_method_is_not_reported_on_the_objects_it_was_trained_on(tmp_path, capsys):
    """A run whose dataset held builtin objects is refused on builtin (one line, exit 2), accepted with
    --allow-seen-objects, and accepted on a set it never saw; a directory split's two sides are disjoint."""
    from hybridgrasp.cli import main
    from hybridgrasp.sim.objects import load_object_set, object_files
    from hybridgrasp.train.run import SEEN_OBJECTS, seen_objects

    run = tmp_path / "run"
    run.mkdir()
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "dataset.json").write_text(json.dumps({"object_sets": {"builtin": ["duck", "mug"]}}))
    (run / "train_config.json").write_text(json.dumps({"data": str(tmp_path / "data"), "seed": 1}))
    assert seen_objects(json.loads((run / "train_config.json").read_text())) == {"builtin": ["duck", "mug"]}
    cfg = EvaluateConfig(policy=(f"hpg={run}",), trials=(1,), seeds=1, out=tmp_path / "ev", progress=False, sim=SMALL)
    with pytest.raises(UserError, match="trained on 2 of the 8 objects of builtin .duck, mug.*allow-seen-objects"):
        evaluate(cfg)
    assert main(["evaluate", "--policy", f"hpg={run}", "--trials", "1", "--seeds", "1",
                 "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err
    assert "--allow-seen-objects" in err and err.count("\n") == 1
    from hybridgrasp.evaluate.stage import check_unseen_objects, parse_method

    check_unseen_objects(EvaluateConfig(policy=(f"hpg={run}",), allow_seen_objects=True), [parse_method(f"hpg={run}")])
    check_unseen_objects(EvaluateConfig(policy=(f"hpg={run}",), objects="random-test"), [parse_method(f"hpg={run}")])
    # the record a run writes wins over what its config implies
    (run / SEEN_OBJECTS).write_text(json.dumps({"random-train": None}))
    check_unseen_objects(EvaluateConfig(policy=(f"hpg={run}",)), [parse_method(f"hpg={run}")])
    with pytest.raises(UserError, match="trained on 899 of the 899"):
        check_unseen_objects(EvaluateConfig(policy=(f"hpg={run}",), objects="random-train"),
                             [parse_method(f"hpg={run}")])
    # a directory's own split: DIR:train and DIR:test
    from hybridgrasp.sim._bullet import pybullet_data_path

    objects = tmp_path / "objs"
    data = Path(pybullet_data_path())
    for name in ("a", "b", "c"):
        (objects / name).mkdir(parents=True)
        urdf = (data / "cube_small.urdf").read_text().replace("cube.obj", str(data / "cube.obj"))
        (objects / name / "model.urdf").write_text(urdf)
    (objects / "split.json").write_text(json.dumps({"train": ["a", "b"], "test": ["c"]}))
    train, test = load_object_set(f"{objects}:train"), load_object_set(f"{objects}:test")
    assert train.names == ("a", "b") and test.names == ("c",) and test.source.endswith(":test")
    assert not object_files(train.source) & object_files(test.source)
    assert object_files(test.source) <= object_files(str(objects))
    (objects / "split.json").write_text(json.dumps({"train": ["a"], "test": ["a"]}))
    with pytest.raises(UserError, match="both sides"):
        load_object_set(f"{objects}:test")


def test_clutter_rounds_are_paired_round_by_round():
    """Three rounds of the same scenes: A clears 3, 2, 1 of 3 objects, B 1, 2, 0: A more in two rounds, a tie in
    one; A alone empties the bin once; per object, the rounds only one of them cleared it in."""
    from hybridgrasp.evaluate.paired import Outcomes, Round, compare_rounds

    objs = ("x", "y", "z")

    def outcomes(label, cleared):
        return Outcomes(label, Path(label), {}, {s: Round(objs, 3, c, 4, len(c)) for s, c in enumerate(cleared)})

    a = outcomes("a", [("x", "y", "z"), ("x", "y"), ("z",)])
    b = outcomes("b", [("x",), ("y", "x"), ()])
    r = compare_rounds(a, b)
    assert (r["rounds"], r["a_more"], r["b_more"], r["ties"]) == (3, 2, 0, 1)
    assert r["only_a_emptied"] == 1 and r["only_b_emptied"] == 0
    assert r["a"]["dr"] == pytest.approx(6 / 9) and r["b"]["dr"] == pytest.approx(3 / 9)
    assert r["objects"]["z"] == {"rounds": 3, "only_a": 2, "only_b": 0, "a": 2 / 3, "b": 0.0, "p": 0.5}
    assert r["objects"]["x"]["only_a"] == 0 and r["objects"]["y"]["only_a"] == 1
    with pytest.raises(UserError, match="starts with"):
        compare_rounds(a, Outcomes("c", Path("c"), {}, {0: Round(("x", "y", "w"), 3, (), 2, 0)}))


def test_paired_runs_pool_scene_by_scene_over_their_pairs(capsys):
    """Two pairs on the same three rounds (and one round only the first pair saw): each round's A - B averaged
    over the pairs, the Wilcoxon test on those means, the t-test across the pairs' mean differences."""
    from hybridgrasp.cli import main
    from hybridgrasp.evaluate.paired import Outcomes, Round, pool

    objs = ("x", "y", "z")

    def outcomes(label, cleared):
        return Outcomes(label, Path(label), {}, {s: Round(objs, 3, c, 4, len(c)) for s, c in enumerate(cleared)})

    a1 = outcomes("a1", [("x", "y", "z"), ("x", "y"), ("z",), ("x",)])
    b1 = outcomes("b1", [("x",), ("y", "x"), (), ()])
    a2 = outcomes("a2", [("x",), ("y",), ("z",)])
    b2 = outcomes("b2", [("x", "y"), ("x",), ()])
    r = pool([(a1, b1), (a2, b2)])
    assert (r["pairs"], r["scenes"]) == (2, 3)  # round 3 is the first pair's alone
    c = r["cleared"]  # differences (2, 0, 1) and (-1, 0, 1): means (0.5, 0, 1)
    assert c["mean_difference"] == pytest.approx(0.5) and c["per_pair"] == pytest.approx([1.0, 0.0])
    assert (c["a_more"], c["b_more"], c["ties"]) == (2, 0, 1)
    assert c["p"] == pytest.approx(0.5)  # exact Wilcoxon on (0.5, 1): both signs alike, 2 of 4 sign patterns
    assert c["t_p"] == pytest.approx(0.5)  # t = 0.5 / (0.707 / sqrt 2) = 1 on 1 degree of freedom
    e = r["emptied"]  # only the first pair's A empties a bin, in round 0
    assert e["per_pair"] == pytest.approx([1 / 3, 0.0]) and (e["a_more"], e["ties"]) == (1, 2)
    other = Outcomes("c", Path("c"), {}, {0: Round(("x", "y", "w"), 3, (), 2, 0)})
    with pytest.raises(UserError, match="other objects"):
        pool([(a1, b1), (other, other)])
    assert main(["evaluate", "paired", "a", "b", "c"]) == 2
    assert "pairs A1 B1 A2 B2" in capsys.readouterr().err


def _results(directory, cells):
    directory.mkdir(parents=True)
    (directory / "results.json").write_text(json.dumps({"cells": cells}))


def _clutter_cell(method, gsr, dr, seeds=(120000, 120001)):
    return {"method": method, "checkpoint": f"runs/{method}", "n": 100, "seeds": list(seeds), "mean": gsr,
            "clutter": {"gsr": {"mean": gsr}, "dr": {"mean": dr}}}


def test_evaluate_runs_gives_the_mean_and_sample_std_over_training_runs(tmp_path, capsys):
    """`evaluate runs`: each run's figures (its mean over seeds) and their mean ± sample std, from runs spread
    over several evaluate directories; runs evaluated on other seeds, or a wrong directory, are refused."""
    from hybridgrasp.cli import main
    from hybridgrasp.evaluate.runs import RunsConfig, run

    _results(tmp_path / "a", [_clutter_cell("hpg-s0", 0.608, 0.567), _clutter_cell("heuristic", 0.76, 0.74)])
    _results(tmp_path / "b", [_clutter_cell("hpg-s1", 0.602, 0.558), _clutter_cell("hpg-s2", 0.625, 0.585)])
    specs = (f"{tmp_path / 'a'}:hpg-s0", f"{tmp_path / 'b'}:hpg-s1", f"{tmp_path / 'b'}:hpg-s2")
    result, text = run(RunsConfig(specs, name="H-PG"))
    assert [r["gsr"] for r in result["runs"]] == [0.608, 0.602, 0.625]
    over = result["over_runs"]
    assert over["gsr"]["mean"] == pytest.approx((0.608 + 0.602 + 0.625) / 3)
    assert over["gsr"]["std"] == pytest.approx(0.011930353, abs=1e-8)  # sqrt(sum of squares / 2)
    assert over["dr"]["min"] == 0.558 and over["dr"]["max"] == 0.585
    assert "| **H-PG, 3 training runs: mean ± std over runs** | **61.2 ± 1.2** | **57.0 ± 1.4** |" in text
    assert "| hpg-s1 (`runs/hpg-s1`) | 60.2 | 55.8 |" in text
    _results(tmp_path / "c", [_clutter_cell("hpg-s3", 0.61, 0.56, seeds=(60000, 60001))])
    for bad in ([*specs[:2], str(tmp_path / "c")], [specs[0], str(tmp_path / "b")], [specs[0], str(tmp_path / "x")],
                [specs[0], f"{tmp_path / 'b'}:hpg-s1", "--trials", "50"]):
        assert main(["evaluate", "runs", *bad]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["evaluate", "runs", *specs, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["over_runs"]["gsr"]["mean"] == pytest.approx(over["gsr"]["mean"])
    single = [{"method": f"hpg-s{i}", "n": 100, "seeds": [120000, 120001], "mean": m} for i, m in enumerate((0.8, 0.9))]
    _results(tmp_path / "d", single)
    result, _ = run(RunsConfig((f"{tmp_path / 'd'}:hpg-s0", f"{tmp_path / 'd'}:hpg-s1")))
    assert list(result["over_runs"]) == ["success"] and result["over_runs"]["success"]["mean"] == pytest.approx(0.85)
    assert main(["evaluate", "runs", specs[0], f"{tmp_path / 'd'}:hpg-s0"]) == 2  # clutter beside single objects


@pytest.mark.slow
def test_sampled_evaluation_draws_from_the_map_reproducibly_and_is_refused_where_nothing_samples(tmp_path,
                                                                                                untrained_hpg):
    """`evaluate --sample`: the learned planner's grasps are drawn from its map, not taken at its best pixel, and
    are the same again on a rerun elsewhere; a planner that has no map of its own to sample from is refused
    rather than evaluated greedily under the flag's name."""
    kw = {"policy": (f"hpg={untrained_hpg}",), "trials": (4,), "seeds": 1, "progress": False, "sim": SMALL}

    def pixels(out: Path) -> list[tuple[int, int]]:
        from hybridgrasp.logs.reader import read_episodes

        return [(s.grasp.u, s.grasp.v) for f in sorted((out / "logs").glob("*.mcap"))
                for e in read_episodes(f, images=False) for s in e.steps]

    evaluate(EvaluateConfig(out=tmp_path / "greedy", **kw))
    evaluate(EvaluateConfig(out=tmp_path / "a", sample=True, **kw))
    evaluate(EvaluateConfig(out=tmp_path / "b", sample=True, **kw))
    greedy, sampled = pixels(tmp_path / "greedy"), pixels(tmp_path / "a")
    assert len(set(sampled)) > 1 and sampled != greedy
    assert pixels(tmp_path / "b") == sampled
    assert json.loads((tmp_path / "a" / "evaluate_config.json").read_text())["sample"] is True
    assert "stochastic policy" in (tmp_path / "a" / "table.md").read_text()
    with pytest.raises(ValueError, match="nothing for the heuristic planner"):
        EvaluateConfig(policy=("heuristic", f"hpg={untrained_hpg}"), sample=True)
