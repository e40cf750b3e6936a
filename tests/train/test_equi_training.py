"""``train equi``: the augmentation's geometry, a tiny online run, resume to the same weights, and refusals."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.train.equi import TrainEquiConfig, schedule, train_equi
from hybridgrasp.train.replay import Transition, augment

TINY_RECIPE = {"base": "zhu", "net": {"pixel_widths": [2, 2], "angle_widths": [2], "crop": 16}, "train_after": 2}
OPTIONS = ["--objects", "builtin", "--checkpoint-every", "4", "--snapshot-every", "6", "--no-progress", "--threads",
           "1"]


@pytest.fixture
def tiny(tmp_path) -> list[str]:
    """Options of a tiny run: its networks in a recipe file (what only recipes set is no command-line option)."""
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY_RECIPE))
    return [*OPTIONS, "--recipe", str(path)]


def test_augment_turns_the_image_the_pixel_and_the_jaw_angle_together():
    depth = np.zeros((33, 33), np.float32)
    depth[16, 16:26] = 1.0  # a bar from the centre along +u
    t = Transition(depth, 24, 16, 0.0, 1.0)
    quarter = augment(t, math.pi / 2, mirror=False)  # +u turns onto +v: the bar now runs down from the centre
    assert (quarter.u, quarter.v) == (16, 24)
    assert quarter.angle == pytest.approx(math.pi / 2) or quarter.angle == pytest.approx(-math.pi / 2)
    assert quarter.depth[24, 16] == pytest.approx(1.0) and quarter.depth[16, 24] == pytest.approx(0.0)
    tilted = augment(Transition(depth, 24, 16, 0.3, 0.0), math.pi / 4, mirror=False)
    assert tilted.angle == pytest.approx(0.3 + math.pi / 4)
    mirrored = augment(Transition(depth, 24, 16, 0.3, 0.0), 0.0, mirror=True)
    assert (mirrored.u, mirrored.v, mirrored.angle) == (8, 16, pytest.approx(-0.3))
    assert mirrored.depth[16, 8] == pytest.approx(1.0)
    assert augment(Transition(depth, 32, 0, 0.0, 0.0), math.pi / 4, mirror=False) is None  # the corner leaves


def test_exploration_decays():
    cfg = TrainEquiConfig(grasps=101, epsilon_grasps=10, tau=(0.01, 0.002))
    assert schedule(cfg, 0) == (1.0, pytest.approx(0.01))
    assert schedule(cfg, 5)[0] == pytest.approx(0.5)
    assert schedule(cfg, 100) == (0.0, pytest.approx(0.002))


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_weights_of_one_never_stopped(tmp_path, tiny):
    whole, halves = tmp_path / "whole", tmp_path / "halves"
    assert main(["train", "equi", "--out", str(whole), "--grasps", "12", *tiny]) == 0
    assert main(["train", "equi", "--out", str(halves), "--grasps", "12", "--stop-after", "5", *tiny]) == 0
    state = json.loads((halves / "state.json").read_text())
    assert 5 <= state["grasps"] < 12
    assert main(["train", "equi", "--out", str(halves), "--grasps", "12", "--resume", *tiny]) == 0
    a, b = load_file(str(whole / "model.safetensors")), load_file(str(halves / "model.safetensors"))
    assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
    assert sorted(p.name for p in whole.glob("grasps-*")) == ["grasps-00000", "grasps-00006", "grasps-00012"]
    snap_a, snap_b = (load_file(str(d / "grasps-00006" / "model.safetensors")) for d in (whole, halves))
    assert all(np.array_equal(snap_a[k], snap_b[k]) for k in snap_a)
    rows = [json.loads(line) for line in (halves / "metrics.jsonl").read_text().splitlines()]
    assert [r["grasps"] for r in rows if "success" in r] == list(range(12))
    assert (whole / "curve.png").stat().st_size > 0
    buffers = sorted((halves / "buffer").glob("*.safetensors"))
    assert sum(len(load_file(str(p))["reward"]) for p in buffers) == 12


def _same(a: Path, b: Path) -> bool:
    x, y = load_file(str(a)), load_file(str(b))
    return set(x) == set(y) and all(np.array_equal(x[k], y[k]) for k in x)


@pytest.mark.slow
def test_averaged_weights_follow_the_online_run_and_resume_with_it(tmp_path, tiny):
    """Polyak averaging changes what the greedy policy plans with, not what the run learns: the online weights
    are those of the run without it, the averaged ones are the model's, and a resume restores both."""
    recipe = tmp_path / "avg.json"
    recipe.write_text(json.dumps({**TINY_RECIPE, "average": 0.9}))
    averaged = [*tiny[:-1], str(recipe)]
    plain, whole, halves = tmp_path / "plain", tmp_path / "whole", tmp_path / "halves"
    assert main(["train", "equi", "--out", str(plain), "--grasps", "12", *tiny]) == 0
    assert main(["train", "equi", "--out", str(whole), "--grasps", "12", *averaged]) == 0
    assert main(["train", "equi", "--out", str(halves), "--grasps", "12", "--stop-after", "5", *averaged]) == 0
    assert main(["train", "equi", "--out", str(halves), "--grasps", "12", "--resume", *averaged]) == 0
    assert _same(plain / "model.safetensors", whole / "online.safetensors")
    assert not _same(whole / "model.safetensors", whole / "online.safetensors")
    assert _same(whole / "model.safetensors", whole / "grasps-00012" / "model.safetensors")
    for name in ("model.safetensors", "online.safetensors", "grasps-00006/model.safetensors"):
        assert _same(whole / name, halves / name), name


@pytest.mark.slow
def test_the_learning_curve_starts_from_the_untrained_weights(tmp_path, tiny):
    """With --eval-rounds, the greedy policy is evaluated before its first grasp (the curve's point at 0) and after
    each snapshot's grasps; the weights at 0 are the initial ones, before any update."""
    import torch

    from hybridgrasp.policies.equi import EquiModel, load_equi

    out = tmp_path / "run"
    assert main(["train", "equi", "--out", str(out), "--grasps", "6", "--eval-rounds", "1", *tiny]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if "eval_gsr" in r]
    assert [r["grasps"] for r in evals] == [0, 6] and all(0.0 <= r["eval_gsr"] <= 1.0 for r in evals)
    untrained, config = load_equi(out / "grasps-00000")
    assert config["grasps"] == 0
    torch.manual_seed(0)  # the run's seed: its initialisation, before any update
    fresh = EquiModel(untrained.net).train()
    initial, saved = fresh.state_dict(), untrained.train().state_dict()
    assert set(initial) == set(saved) and all(torch.equal(initial[k], saved[k]) for k in initial)
    assert not _same(out / "grasps-00000" / "model.safetensors", out / "grasps-00006" / "model.safetensors")


@pytest.mark.slow
def test_a_corrupt_buffer_or_another_setting_refuses_to_resume_in_one_line(tmp_path, capsys, tiny):
    out = tmp_path / "run"
    assert main(["train", "equi", "--out", str(out), "--grasps", "12", "--stop-after", "5", *tiny]) == 0
    before = (out / "model.safetensors").read_bytes()
    assert main(["train", "equi", "--out", str(out), "--grasps", "13", "--resume", *tiny]) == 2
    assert "--grasps" in capsys.readouterr().err
    chunk = sorted((out / "buffer").glob("*.safetensors"))[0]
    chunk.write_bytes(b"not a safetensors file")
    assert main(["train", "equi", "--out", str(out), "--grasps", "12", "--resume", *tiny]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and chunk.name in err[0] and "Traceback" not in err[0]
    assert (out / "model.safetensors").read_bytes() == before


@pytest.mark.slow
def test_single_objects_are_refused():
    from hybridgrasp.sim import SimConfig

    with pytest.raises(ValueError, match="clutter"):
        TrainEquiConfig(sim=SimConfig())
    with pytest.raises(UserError):
        train_equi(TrainEquiConfig(out=__import__("pathlib").Path("/nonexistent/x"), objects="no-such-set"))


@pytest.mark.slow
def test_the_hpg_objective_raises_the_successes_log_probability_and_ignores_equal_rewards():
    import torch

    from hybridgrasp.policies.equi import EquiModel, EquiNetConfig
    from hybridgrasp.train.equi import hpg_loss

    torch.manual_seed(0)
    model = EquiModel(EquiNetConfig(pixel_widths=(2, 2), angle_widths=(2,), crop=16))
    depth = np.full((32, 32), 0.6, np.float32)
    depth[10:20, 10:20] = 0.55  # a box 5 cm high on a floor 0.6 m away
    won, lost = Transition(depth, 12, 12, 0.3, 1.0), Transition(depth, 17, 17, -0.5, 0.0)
    assert float(hpg_loss(model, [won, won], floor=0.6)["loss"]) == 0.0  # no advantage when all are alike

    def log_probs():
        from hybridgrasp.policies.nets import preprocess

        with torch.no_grad():
            x = preprocess(depth[None])
            return torch.log_softmax(model.pixel_values(x).reshape(-1), 0)[[12 * 32 + 12, 17 * 32 + 17]]

    before = log_probs()
    optimizer = torch.optim.SGD(model.parameters(), lr=0.05)
    for _ in range(3):
        optimizer.zero_grad()
        hpg_loss(model, [won, lost], floor=0.6)["loss"].backward()
        optimizer.step()
    after = log_probs()
    assert after[0] - after[1] > before[0] - before[1]


def test_the_learning_curve_is_the_runs_mean_and_band_with_the_baselines_as_lines(tmp_path, capsys):
    for seed, values in ((0, (0.5, 0.7)), (1, (0.6, 0.9))):
        run = tmp_path / f"r{seed}"
        run.mkdir()
        (run / "state.json").write_text(json.dumps({"algo": "equi", "grasps": 400}))
        rows = [{"grasps": 200 * (i + 1), "eval_gsr": v, "eval_dr": v} for i, v in enumerate(values)]
        (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "ev").mkdir()
    scores = (("heuristic", 0.71), ("search", 1.0), ("hpg-s0", 0.7), ("hpg-s1", 0.8), ("hpg-s10", 0.6),
              ("hpg-ridge", 0.1))
    cells = [{"method": m, "clutter": {"gsr": {"mean": g}}} for m, g in scores]
    (tmp_path / "ev" / "results.json").write_text(json.dumps({"cells": cells}))
    argv = ["train", "curves", str(tmp_path / "r0"), str(tmp_path / "r1"), "--baseline", f"heuristic={tmp_path}/ev",
            "--baseline", f"search={tmp_path}/ev", "--baseline", f"hpg={tmp_path}/ev", "--out",
            str(tmp_path / "c.png"), "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["grasps"] == [200, 400]
    assert out["mean"] == pytest.approx([55.0, 80.0]) and out["low"] == [50.0, 70.0] and out["high"] == [60.0, 90.0]
    # a method's training runs (METHOD-sN, not another method that shares the prefix) as one line, their mean
    assert out["baselines"] == {"heuristic": 0.71, "search": 1.0, "hpg, mean of 3 runs": pytest.approx(0.7)}
    assert (tmp_path / "c.png").stat().st_size > 10_000
    assert main([*argv[:5], "--baseline", f"ggcnn={tmp_path}/ev", "--out", str(tmp_path / "d.png")]) == 2


@pytest.mark.slow
def test_a_run_under_the_sensor_model_learns_from_filled_images(tmp_path, tiny):
    """The sensor's holes are filled before a grasp is planned and stored, so the weights stay finite."""
    run = tmp_path / "kinect"
    assert main(["train", "equi", "--out", str(run), "--grasps", "8", "--sim.scene.layout", "pile",
                 "--sim.scene.depth-noise.sensor", "kinect", *tiny]) == 0
    weights = load_file(str(run / "model.safetensors"))
    assert all(np.isfinite(w).all() for w in weights.values())
    stored = [load_file(str(p))["depth"] for p in sorted((run / "buffer").glob("*.safetensors"))]
    assert sum(len(d) for d in stored) == 8 and all(np.isfinite(d).all() for d in stored)


@pytest.mark.slow
def test_a_joint_map_learns_its_own_q_at_each_grasp_and_refuses_another_objective(tmp_path):
    """The ablation of the two-stage action: a tiny joint-map run trains (one loss, on the map's Q(phi) at each
    grasp's pixel and angle) and moves its weights; with Zhu's objective, which needs q2, it is refused."""
    from hybridgrasp.policies.equi import EquiNetConfig

    recipe = tmp_path / "joint.json"
    recipe.write_text(json.dumps({"base": "joint", "net": {"pixel_widths": [2, 2], "joint": True},
                                  "train_after": 2}))
    out = tmp_path / "run"
    assert main(["train", "equi", "--out", str(out), "--grasps", "6", *OPTIONS, "--recipe", str(recipe)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["net"]["joint"] is True
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    losses = [r["joint_loss"] for r in rows if "joint_loss" in r]
    assert len(losses) == 5 and all(math.isfinite(x) and x >= 0 for x in losses)  # updates from the 2nd grasp
    assert not any("angle_loss" in r for r in rows)
    import torch

    from hybridgrasp.policies.equi import EquiModel

    torch.manual_seed(0)  # the run's initial weights (seed 0), as the trainer draws them
    initial = EquiModel(EquiNetConfig(pixel_widths=(2, 2), joint=True)).state_dict()
    trained = load_file(str(out / "model.safetensors"))
    assert main(["train", "equi", "--out", str(tmp_path / "one"), "--grasps", "1", *OPTIONS, "--recipe",
                 str(recipe)]) == 0  # one grasp, no update (train_after 2): the initial weights
    assert _same_as(tmp_path / "one" / "model.safetensors", initial)
    assert set(trained) == set(initial) and any("harmonics" in k for k in trained)
    assert all(not np.array_equal(trained[k], initial[k].numpy()) for k in ("pixel.harmonics", "pixel.head.weight"))
    with pytest.raises(ValueError, match="reward objective"):
        TrainEquiConfig(objective="q", net=EquiNetConfig(joint=True))


def _same_as(path: Path, state: dict) -> bool:
    saved = load_file(str(path))
    return set(saved) == set(state) and all(np.array_equal(saved[k], state[k].numpy()) for k in saved)
