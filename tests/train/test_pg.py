"""H-PG and Vanilla-PG: the math against hand-computed values, the freeze, resume, and a CI-sized run."""

import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hybridgrasp.policies.hpg import HybridActor, angle_mean, hybrid_log_prob, wrap
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.train.hpg import freeze_encoder, run_hpg, train_pg
from hybridgrasp.train.objective import AngleTerm, Batch, JawFootprint, advantages, footprint_log_prob, pg_step
from hybridgrasp.train.recipes import TrainHPGConfig, TrainVPGConfig
from hybridgrasp.train.schedule import FROZEN, PRETRAIN, discount, epsilon, sigma, switch_iteration

TINY = SimConfig(scene=SceneConfig(image_size=32))


def test_hybrid_log_prob_by_hand():
    logits = torch.tensor([[0.0, math.log(3.0)]])  # softmax: 1/4, 3/4
    mean = torch.tensor([[0.2, -0.5]])
    log_p, log_phi = hybrid_log_prob(logits, mean, torch.tensor([1]), torch.tensor([-0.3]), sigma=0.5)
    assert float(log_p) == pytest.approx(math.log(0.75))
    expected = -0.5 * (0.2 / 0.5) ** 2 - math.log(0.5 * math.sqrt(2 * math.pi))
    assert float(log_phi) == pytest.approx(expected)


def test_angle_density_respects_jaw_symmetry():
    # phi = pi/2 - 0.05 and mean -pi/2 + 0.05 are 0.1 apart on the circle of jaw lines.
    logits, mean = torch.zeros(1, 1), torch.tensor([[-math.pi / 2 + 0.05]])
    _, near = hybrid_log_prob(logits, mean, torch.tensor([0]), torch.tensor([math.pi / 2 - 0.05]), 0.2)
    _, same = hybrid_log_prob(logits, mean, torch.tensor([0]), torch.tensor([-math.pi / 2 + 0.15]), 0.2)
    assert float(near) == pytest.approx(float(same), abs=1e-5)
    assert float(wrap(torch.tensor(math.pi / 2))) == pytest.approx(-math.pi / 2)


@pytest.mark.slow
@pytest.mark.parametrize("start, target", [(1.2, -1.2), (-1.0, 1.2), (0.3, -0.4)])
def test_the_circular_angle_means_learn_across_the_seam_and_tanh_does_not(start, target):
    """Maximising log pi(phi|s, p) for one target jaw angle: the vector mean reaches it the short way, also
    across +-pi/2; the tanh-bounded mean gets it only when no seam lies between, else it stalls at the bound."""
    starts = {"tanh": [math.atanh(start / (math.pi / 2))],
              "vector": [math.cos(2 * start), math.sin(2 * start)]}

    def fit(kind):
        raw = torch.tensor(starts[kind], requires_grad=True)
        assert angle_mean(raw[None, :, None], kind).item() == pytest.approx(start, abs=1e-5)
        opt = torch.optim.Adam([raw], lr=0.05)
        for _ in range(300):
            _, log_phi = hybrid_log_prob(torch.zeros(1, 1), angle_mean(raw[None, :, None], kind), torch.tensor([0]),
                                         torch.tensor([target]), 0.2)
            opt.zero_grad()
            (-log_phi.sum()).backward()
            opt.step()
        return abs(wrap(angle_mean(raw[None, :, None], kind) - target).item())

    assert fit("vector") < 0.02
    crosses = abs(start - target) > math.pi / 2  # the short way passes the seam
    assert (fit("tanh") > 0.3) == crosses


def test_advantages_eq6_and_eq7_by_hand():
    batch = Batch(np.zeros((5, 2, 2), np.float32), np.zeros(5, int), np.zeros(5), np.array([1.0, 0, 1, 0, 0]),
                  np.array([0, 0, 1, 2, 3]))
    assert advantages(batch, PRETRAIN).tolist() == [1.0, 0.0, 1.0, 0.0, 0.0]  # episode 0: 1 + 0, then 0
    assert advantages(batch, FROZEN).tolist() == pytest.approx([0.6, -0.4, 0.6, -0.4, -0.4])


def test_schedules_follow_section_3():
    cfg = TrainHPGConfig(iterations=1500)
    assert switch_iteration(cfg) == 150
    assert epsilon(cfg, 0) == 1.0 and epsilon(cfg, 450) == pytest.approx(0.05) and epsilon(cfg, 1400) == 0.05
    assert epsilon(cfg, 225) == pytest.approx(1 - 0.95 / 2)
    assert sigma(cfg, 0) == 0.4 and sigma(cfg, 1000) == pytest.approx(0.1)


def test_frozen_step_changes_heads_only():
    torch.manual_seed(0)
    model = HybridActor()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    freeze_encoder(model)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    batch = Batch(np.random.default_rng(0).random((4, 32, 32), dtype=np.float32), np.array([0, 5, 9, 100]),
                  np.array([0.1, -0.2, 0.3, 1.0]), np.array([1.0, 0.0, 0.0, 1.0]), np.arange(4))
    pg_step(model, optimizer, batch, FROZEN, 0.2)
    after = model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before if k.startswith("encoder."))
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("position_head."))
    assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith("angle_head."))


def test_leaving_out_zero_advantage_grasps_takes_the_same_step():
    """Under Eq. 6 a failure's advantage is zero: pg_step skips it, and the step must equal the full-batch one."""
    rng = np.random.default_rng(1)
    batch = Batch(rng.random((4, 32, 32), dtype=np.float32), np.array([3, 50, 900, 7]),
                  np.array([0.1, -0.2, 0.3, 1.0]), np.array([1.0, 0.0, 1.0, 0.0]), np.arange(4))
    torch.manual_seed(0)
    model, reference = HybridActor(), HybridActor()
    reference.load_state_dict(model.state_dict())
    initial = model.position_head[0].weight.detach().clone()
    stats = pg_step(model, torch.optim.SGD(model.parameters(), lr=0.1), batch, PRETRAIN, 0.2)
    assert stats["active"] == 2
    logits, mean = reference(preprocess(batch.depth))
    log_p, log_phi = hybrid_log_prob(logits, mean, torch.as_tensor(batch.pixel), torch.as_tensor(batch.angle,
                                     dtype=torch.float32), 0.2)
    adv = torch.as_tensor(advantages(batch, PRETRAIN), dtype=torch.float32)
    loss = -((log_p + log_phi) * adv).mean()
    sgd = torch.optim.SGD(reference.parameters(), lr=0.1)
    loss.backward()
    sgd.step()
    assert stats["loss"] == pytest.approx(loss.item(), rel=1e-5)
    pulled = [0, 2]  # the two successes: how far the angle map was from their angles, at their pixels
    at_pixel = mean.detach()[pulled, batch.pixel[pulled]]
    off = wrap(torch.as_tensor(batch.angle[pulled], dtype=torch.float32) - at_pixel).abs()
    assert stats["angle_error"] == pytest.approx(off.mean().item(), rel=1e-5)
    for (name, a), b in zip(model.state_dict().items(), reference.state_dict().values(), strict=True):
        assert torch.allclose(a, b, atol=1e-6), name
    assert not torch.equal(model.position_head[0].weight, initial)  # and it is a step, not a no-op


def test_the_natural_angle_step_scales_the_angle_heads_gradient_by_sigma_squared():
    """--angle-step natural: the angle term's gradient times sigma^2, the position term's unchanged."""
    rng = np.random.default_rng(2)
    batch = Batch(rng.random((3, 32, 32), dtype=np.float32), np.array([5, 60, 700]), np.array([0.4, -0.3, 1.2]),
                  np.array([1.0, 0.0, 1.0]), np.arange(3))
    torch.manual_seed(0)
    start = HybridActor()
    steps = {}
    terms = {"score": AngleTerm("score"), "natural": AngleTerm("natural")}
    for kind, term in terms.items():
        model = HybridActor()
        model.load_state_dict(start.state_dict())
        freeze_encoder(model)
        pg_step(model, torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=1.0), batch, FROZEN,
                0.25, term)
        steps[kind] = {k: v - start.state_dict()[k] for k, v in model.state_dict().items() if "head" in k}
    for name, step in steps["score"].items():
        angle = name.startswith("angle_head")
        torch.testing.assert_close(steps["natural"][name], step * 0.25 ** 2 if angle else step, rtol=1e-4, atol=1e-7)
    assert float(steps["score"]["angle_head.4.weight"].abs().max()) > 0
    with pytest.raises(ValueError, match="angle_step"):
        TrainHPGConfig(angle_step="fisher")


def test_the_footprint_angle_term_is_the_pixel_term_averaged_over_the_jaws():
    """--angle-target footprint: sum_k w_k log N(phi; M_phi[k], sigma); one-hot weights give Eq. 1b's term,
    and the gradient on M_phi is w_k (phi - M_phi[k]) / sigma^2 at each footprint pixel, nothing elsewhere."""
    mean = torch.tensor([[0.2, -0.5, 1.4, 0.0]], requires_grad=True)
    angle, sigma = torch.tensor([-0.9]), 0.5
    _, at_pixel = hybrid_log_prob(torch.zeros(1, 4), mean.detach(), torch.tensor([2]), angle, sigma)
    one_hot = torch.tensor([[0.0, 0.0, 1.0, 0.0]])
    assert float(footprint_log_prob(mean, one_hot, angle, sigma).detach()) == pytest.approx(float(at_pixel))
    weights = torch.tensor([[0.5, 0.25, 0.25, 0.0]])
    footprint_log_prob(mean, weights, angle, sigma).backward()
    # 1.4 -> -0.9 is a turn of -2.3 + pi = +0.84 the short way round the circle of jaw lines
    d = [-0.9 - 0.2, -0.9 + 0.5, -0.9 - 1.4 + math.pi, 0.0]
    expected = [w * x / sigma ** 2 for w, x in zip([0.5, 0.25, 0.25, 0.0], d, strict=True)]
    torch.testing.assert_close(mean.grad[0], torch.tensor(expected, dtype=torch.float32))


def test_the_jaw_footprint_weights_cover_the_jaws_along_the_closing_line():
    sim = SimConfig()
    from hybridgrasp.sim.world import make_camera

    footprint = JawFootprint(make_camera(sim), sim.gripper)
    angle = np.array([0.0, math.pi / 2 - 0.01, 0.6])
    pixel = np.array([64 * 128 + 40, 100 * 128 + 90, 20 * 128 + 64])
    depth = np.full((3, 128, 128), 0.4, np.float32)  # 22.5 cm below the camera: a tall object's top
    w = footprint.weights(depth, pixel, angle)
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-6)
    for i, (index, phi) in enumerate(zip(pixel, angle, strict=True)):
        v, u = divmod(int(index), 128)
        ys, xs = np.nonzero(w[i].reshape(128, 128))
        assert w[i, index] > 0 and abs(xs.mean() - u) < 0.6 and abs(ys.mean() - v) < 0.6
        _, axes = np.linalg.eigh(np.cov(np.stack([xs, ys])))
        long_axis = math.atan2(axes[1, 1], axes[0, 1])  # the centre third of the jaw span beats the pad width
        assert abs(float(wrap(torch.tensor(long_axis - phi)))) < math.radians(10)
    table = footprint.weights(np.full((1, 128, 128), 0.6, np.float32), pixel[:1], angle[:1])
    assert (table > 0).sum() < (w[0] > 0).sum() / 1.5  # farther from the camera the jaws cover fewer pixels


def test_pg_step_with_a_footprint_takes_the_step_of_the_footprint_loss():
    """pg_step(..., footprint) is -(log pi(p|s) + sigma^2 sum_k w_k log N(phi; M_phi[k])) A, one SGD step."""
    from hybridgrasp.sim.world import make_camera

    rng = np.random.default_rng(3)
    batch = Batch(0.3 + 0.01 * rng.random((3, 32, 32), dtype=np.float32), np.array([16 * 32 + 16, 8 * 32 + 20, 40]),
                  np.array([1.0, -0.4, 0.2]), np.array([1.0, 0.0, 1.0]), np.arange(3))
    sim = SimConfig(scene=SceneConfig(image_size=32))
    footprint = JawFootprint(make_camera(sim), sim.gripper)
    w = footprint.weights(batch.depth, batch.pixel, batch.angle)
    assert ((w > 0).sum(1) > 4).all()  # several pixels per grasp, so this is not the pixel loss again
    torch.manual_seed(0)
    model, reference = HybridActor(), HybridActor()
    reference.load_state_dict(model.state_dict())
    sgd = torch.optim.SGD(model.parameters(), lr=0.1)
    pg_step(model, sgd, batch, PRETRAIN, 0.3, AngleTerm("natural", footprint))
    logits, mean = reference(preprocess(batch.depth))
    log_p, _ = hybrid_log_prob(logits, mean, torch.as_tensor(batch.pixel), torch.tensor([1.0, -0.4, 0.2]), 0.3)
    log_phi = footprint_log_prob(mean, torch.from_numpy(w), torch.tensor([1.0, -0.4, 0.2]), 0.3)
    loss = -((log_p + 0.09 * log_phi) * torch.tensor([1.0, 0.0, 1.0])).mean()
    loss.backward()
    torch.optim.SGD(reference.parameters(), lr=0.1).step()
    for (name, a), b in zip(model.state_dict().items(), reference.state_dict().values(), strict=True):
        assert torch.allclose(a, b, atol=1e-6), name
    torch.manual_seed(0)
    plain = HybridActor()
    pg_step(plain, torch.optim.SGD(plain.parameters(), lr=0.1), batch, PRETRAIN, 0.3, AngleTerm("natural"))
    assert not torch.allclose(plain.angle_head[4].weight, model.angle_head[4].weight, atol=1e-6)
    with pytest.raises(ValueError, match="angle_target"):
        TrainHPGConfig(angle_target="disk")


def tiny(out, algo="hpg", **kw):
    """A CI-sized run's config: 4 iterations of 2 grasps at 32 px (H-PG's switch at 2)."""
    base = dict(out=out, iterations=4, batch=2, explore_fraction=0.5, eval_every=2, eval_episodes=2,
                checkpoint_every=1, progress=False, sim=TINY)
    if algo == "hpg":
        return TrainHPGConfig(**{**base, "switch_fraction": 0.5, **kw})
    return TrainVPGConfig(**{**base, **kw})


def weights(run):
    return load_file(str(run / "model.safetensors"))


@pytest.mark.slow
def test_hpg_freezes_the_encoder_after_the_switch_and_resume_matches(tmp_path):
    _, stopped = run_hpg(tiny(tmp_path / "a", stop_after=2))  # the switch is at iteration 2
    at_switch = weights(tmp_path / "a")
    result, text = run_hpg(tiny(tmp_path / "a", resume=True))
    total = result["iterations"]
    assert f"2 of {total} iterations ->" in stopped and f"): {total} iterations ->" in text
    end = weights(tmp_path / "a")
    assert all(torch.equal(at_switch[k], end[k]) for k in end if k.startswith("encoder."))
    assert any(not torch.equal(at_switch[k], end[k]) for k in end if k.startswith("position_head."))
    train_pg(tiny(tmp_path / "b"), "hpg")
    straight = weights(tmp_path / "b")
    assert all(torch.equal(straight[k], end[k]) for k in end)
    assert result["final_eval_success"] is not None
    files = {p.name for p in (tmp_path / "a").iterdir()}
    assert {"curve.png", "eval.csv", "metrics.jsonl", "rollouts-00000.mcap"} <= files


@pytest.mark.slow
def test_resume_refuses_settings_that_would_splice_two_runs(tmp_path):
    """--resume with another update, schedule or scene setting is refused by name; the refused call changes
    nothing, and settings that do not change what is computed may be given anew."""
    from hybridgrasp.errors import UserError

    run = tmp_path / "r"
    train_pg(tiny(run, stop_after=1), "hpg")
    before = weights(run)
    for kw, name in [({"angle_step": "natural"}, "--angle-step"), ({"iterations": 6}, "--iterations"),
                     ({"sim": SimConfig(scene=SceneConfig(image_size=32, num_objects=2))}, "--sim.scene.num-objects")]:
        with pytest.raises(UserError, match=name):
            train_pg(tiny(run, resume=True, **kw), "hpg")
    assert all(torch.equal(before[k], v) for k, v in weights(run).items())
    train_pg(tiny(run, resume=True, workers=2, stop_after=2), "hpg")
    assert json.loads((run / "state.json").read_text())["iteration"] == 2


@pytest.mark.slow
def test_a_run_branched_from_a_first_phase_equals_one_that_trained_it(tmp_path):
    """--branch-from: Vanilla-PG started from an H-PG run's first phase ends with the weights, metrics and
    first-phase logs of a Vanilla-PG run trained from scratch; other settings or no first phase are refused."""
    from hybridgrasp.errors import UserError
    from hybridgrasp.logs.reader import read_episodes

    train_pg(tiny(tmp_path / "h"), "hpg")  # the switch is at iteration 2
    assert json.loads((tmp_path / "h" / "first-phase" / "state.json").read_text())["iteration"] == 2
    for record in ("train_config.json", "objects.json"):  # evaluate checks a kept first phase's seeds and objects
        assert (tmp_path / "h" / "first-phase" / record).read_text() == (tmp_path / "h" / record).read_text()
    train_pg(tiny(tmp_path / "b", "vpg", branch_from=tmp_path / "h"), "vpg")
    train_pg(tiny(tmp_path / "v", "vpg"), "vpg")
    branched, straight = weights(tmp_path / "b"), weights(tmp_path / "v")
    assert all(torch.equal(branched[k], straight[k]) for k in straight)
    assert not torch.equal(branched["encoder.down.0.0.weight"], weights(tmp_path / "h")["encoder.down.0.0.weight"])

    def rows(run):
        lines = (run / "metrics.jsonl").read_text().splitlines()
        return [(r["iteration"], r["phase"], r["eval_success"], r["loss"]) for r in map(json.loads, lines)]

    assert rows(tmp_path / "b") == rows(tmp_path / "v")
    assert [r[0] for r in rows(tmp_path / "b")] == [0, 1, 2, 3]
    first = {e.iteration for e in read_episodes(sorted((tmp_path / "b").glob("rollouts-*.mcap")))}
    assert first == {0, 1, 2, 3}  # the first phase's grasps came with the branch
    # a branch stopped before its first iteration resumes from the branch point
    train_pg(tiny(tmp_path / "k", "vpg", branch_from=tmp_path / "h", stop_after=2), "vpg")
    train_pg(tiny(tmp_path / "k", "vpg", branch_from=tmp_path / "h", resume=True), "vpg")
    assert all(torch.equal(weights(tmp_path / "k")[k], straight[k]) for k in straight)
    with pytest.raises(UserError, match="--lr"):
        train_pg(tiny(tmp_path / "c", "vpg", branch_from=tmp_path / "h", lr=1e-3), "vpg")
    with pytest.raises(UserError, match="--batch"):  # its first phase collected online: --batch fed it
        train_pg(tiny(tmp_path / "c", branch_from=tmp_path / "h", batch=3), "hpg")
    # --frozen-lr acts only after the switch: an H-PG branch may set it, and its second phase differs
    train_pg(tiny(tmp_path / "f", branch_from=tmp_path / "h", frozen_lr=1e-5), "hpg")
    assert any(not torch.equal(weights(tmp_path / "f")[k], v) for k, v in weights(tmp_path / "h").items())
    train_pg(tiny(tmp_path / "e", stop_after=1), "hpg")
    with pytest.raises(UserError, match="first-phase"):
        train_pg(tiny(tmp_path / "d", "vpg", branch_from=tmp_path / "e"), "vpg")


@pytest.mark.slow
def test_a_logged_first_phase_lengthened_on_resume_is_the_longer_run(tmp_path):
    """--resume with --iterations and --switch-fraction moving the switch later, before the run has left its logged
    first phase: the weights and metrics of a run started with the later switch; the first phase kept at the old
    switch is renamed, not lost. A changed exploration schedule, or a run past its switch, is refused."""
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
    from hybridgrasp.errors import UserError

    collect(CollectConfig(out=tmp_path / "h.mcap", policy="heuristic", episodes=6, seed=3, progress=False, sim=TINY))
    build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "h.mcap",), out=tmp_path / "pg"))
    logged = dict(pretrain_batches=tmp_path / "pg", pretrain_batch=5, eval_every=2)
    longer = dict(iterations=6, switch_fraction=4 / 6, explore_fraction=2 / 6)  # the switch at 4, exploring over 2
    train_pg(tiny(tmp_path / "a", **logged), "hpg")  # the switch at 2, and 2 online iterations after it
    train_pg(tiny(tmp_path / "l", **logged, stop_after=2), "hpg")
    before = weights(tmp_path / "l")
    with pytest.raises(UserError, match=r"--explore-fraction 0\.333"):
        train_pg(tiny(tmp_path / "l", **logged, **{**longer, "explore_fraction": 0.5}, resume=True), "hpg")
    assert all(torch.equal(before[k], v) for k, v in weights(tmp_path / "l").items())
    train_pg(tiny(tmp_path / "l", **logged, **longer, resume=True), "hpg")
    train_pg(tiny(tmp_path / "s", **logged, **longer), "hpg")
    lengthened, straight = weights(tmp_path / "l"), weights(tmp_path / "s")
    assert all(torch.equal(lengthened[k], straight[k]) for k in straight)
    assert not torch.equal(lengthened["encoder.down.0.0.weight"], weights(tmp_path / "a")["encoder.down.0.0.weight"])

    def rows(run):
        return [(r["iteration"], r["phase"], r["loss"], r["eval_success"])
                for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())]

    assert rows(tmp_path / "l") == rows(tmp_path / "s")
    assert [r[1] for r in rows(tmp_path / "l")] == [PRETRAIN] * 4 + [FROZEN] * 2
    for name, at in (("first-phase", 4), ("first-phase-2", 2)):
        assert json.loads((tmp_path / "l" / name / "state.json").read_text())["iteration"] == at
    assert torch.equal(load_file(str(tmp_path / "l" / "first-phase" / "model.safetensors"))["encoder.down.0.0.weight"],
                       load_file(str(tmp_path / "s" / "first-phase" / "model.safetensors"))["encoder.down.0.0.weight"])
    with pytest.raises(UserError, match="--iterations"):  # past its switch, the online phase has begun
        train_pg(tiny(tmp_path / "a", **logged, iterations=8, resume=True), "hpg")


@pytest.mark.slow
def test_first_phase_passes_size_the_logged_first_phase_to_its_rows(tmp_path, capsys):
    """--first-phase-passes P: a run whose switch comes before P passes over its rows runs as the run with its
    switch there (as many online iterations after it, exploring over as many), records that schedule, and resumes
    under the same option, and a Vanilla-PG branch of it goes on to the same length; where the switch comes later,
    or without logged rows, nothing changes."""
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
    from hybridgrasp.train.schedule import sized_first_phase

    collect(CollectConfig(out=tmp_path / "h.mcap", policy="heuristic", episodes=6, seed=3, progress=False, sim=TINY))
    rows = build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "h.mcap",), out=tmp_path / "pg"))["rows"]
    logged = dict(pretrain_batches=tmp_path / "pg", pretrain_batch=5, eval_every=2)
    passes = 20 / rows  # 4 iterations of 5 rows: the switch moves from 2 to 4
    train_pg(tiny(tmp_path / "s", **logged, iterations=6, switch_fraction=4 / 6, explore_fraction=2 / 6), "hpg")
    train_pg(tiny(tmp_path / "p", **logged, first_phase_passes=passes, stop_after=3), "hpg")
    assert "the first phase runs 4 iterations" in capsys.readouterr().err
    train_pg(tiny(tmp_path / "p", **logged, first_phase_passes=passes, resume=True), "hpg")
    sized, straight = weights(tmp_path / "p"), weights(tmp_path / "s")
    assert all(torch.equal(sized[k], straight[k]) for k in straight)
    recorded = json.loads((tmp_path / "p" / "train_config.json").read_text())
    assert (recorded["iterations"], recorded["switch_fraction"], recorded["explore_fraction"]) == (6, 4 / 6, 2 / 6)
    assert json.loads((tmp_path / "p" / "first-phase" / "state.json").read_text())["iteration"] == 4
    # Vanilla-PG branched from it with the schedule it was sized from: as many online iterations after its switch
    train_pg(tiny(tmp_path / "v", "vpg", branch_from=tmp_path / "p", stop_after=5), "vpg")
    assert "going on with its schedule, --iterations 6" in capsys.readouterr().err
    train_pg(tiny(tmp_path / "v", "vpg", branch_from=tmp_path / "p", resume=True), "vpg")
    vpg = json.loads((tmp_path / "v" / "train_config.json").read_text())
    assert (vpg["iterations"], vpg["explore_fraction"]) == (6, 2 / 6)
    assert [r["iteration"] for r in map(json.loads, (tmp_path / "v" / "metrics.jsonl").read_text().splitlines())] \
        == list(range(6))
    short = tiny(tmp_path / "n", **logged, first_phase_passes=passes / 4)  # 1 pass: before the switch at 2
    assert sized_first_phase(short, rows) == short
    online = tiny(tmp_path / "o", first_phase_passes=passes)
    assert sized_first_phase(online, rows) == online


@pytest.mark.slow
def test_vpg_keeps_training_the_encoder(tmp_path):
    train_pg(tiny(tmp_path / "v", "vpg", stop_after=2), "vpg")
    mid = weights(tmp_path / "v")
    train_pg(tiny(tmp_path / "v", "vpg", resume=True), "vpg")
    end = weights(tmp_path / "v")
    assert any(not torch.equal(mid[k], end[k]) for k in end if k.startswith("encoder."))


@pytest.mark.slow
def test_training_logs_record_exploration_and_policy(tmp_path):
    from hybridgrasp.logs.reader import read_episodes

    train_pg(tiny(tmp_path / "l", iterations=2, explore_fraction=1.0, epsilon_end=0.5), "hpg")
    sources = {s.source for e in read_episodes(sorted((tmp_path / "l").glob("rollouts-*.mcap"))) for s in e.steps}
    assert "exploration" in sources


def test_resize_upsampling_has_no_lattice_and_the_paper_default_does():
    """A constant feature map through each upsampling layer: the paper's stride-2 3x3 transposed convolution
    gives a period-2 pattern (uneven overlap), our 'resize' deviation gives a constant interior."""
    from hybridgrasp.policies.hpg import _up

    torch.manual_seed(0)
    x = torch.ones(1, 8, 8, 8)
    for upsample, lattice in (("transposed", True), ("resize", False)):
        layer = _up(8, 4, upsample)[:-1]  # without the ReLU
        with torch.no_grad():
            y = layer(x)[0, :, 2:-2, 2:-2]
        assert y.shape[-1] == 12
        spread = float((y - y.mean(dim=(1, 2), keepdim=True)).abs().max())
        assert (spread > 1e-3) is lattice, upsample


def test_pooling_before_the_relu_is_the_papers_order_exactly():
    """The encoder max-pools before each ReLU (cheaper); outputs and gradients equal the paper's order."""
    torch.manual_seed(0)
    ours = HybridActor(upsample="resize")
    paper = HybridActor(upsample="resize")
    paper.load_state_dict(ours.state_dict())
    for block in paper.encoder.down:
        block[1], block[2] = block[2], block[1]
    assert isinstance(paper.encoder.down[0][1], torch.nn.ReLU)
    assert isinstance(ours.encoder.down[0][1], torch.nn.MaxPool2d)
    x = torch.randn(2, 1, 64, 64) * 0.02
    outs = []
    for model in (ours, paper):
        logits, mean = model(x)
        (logits.logsumexp(-1).sum() + mean.sum()).backward()
        outs.append((logits, mean, model.encoder.down[1][0].weight.grad))
    for a, b in zip(*outs, strict=True):
        torch.testing.assert_close(a, b)


def test_the_upsampling_and_angle_choices_travel_with_the_checkpoint(tmp_path):
    from hybridgrasp.policies.hpg import load_actor

    result = train_pg(tiny(tmp_path / "r", upsample="resize", angle="vector", iterations=1), "hpg")
    assert result["iterations"] == 1
    model, config = load_actor(tmp_path / "r")
    assert (config["upsample"], config["angle"]) == ("resize", "vector")
    assert isinstance(model.encoder.up[0][0], torch.nn.Upsample)
    assert model.angle_head[-1].out_channels == 2
    with torch.no_grad():
        _, mean = model(torch.randn(2, 1, 32, 32) * 0.01)
    assert mean.shape == (2, 32 * 32) and float(mean.abs().max()) <= math.pi / 2
    with pytest.raises(ValueError, match="upsample"):
        TrainHPGConfig(upsample="bicubic")
    with pytest.raises(ValueError, match="angle"):
        TrainHPGConfig(angle="sincos")


@pytest.mark.slow
def test_pretrain_batches_replace_the_first_phase_only(tmp_path, monkeypatch):
    """--pretrain-batches: the iterations before the switch read logged grasps, the later ones collect."""
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
    from hybridgrasp.errors import UserError
    from hybridgrasp.logs.reader import read_episodes

    collect(CollectConfig(out=tmp_path / "h.mcap", policy="heuristic", episodes=6, seed=3, progress=False, sim=TINY))
    build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "h.mcap",), out=tmp_path / "pg"))
    cfg = tiny(tmp_path / "p", pretrain_batches=tmp_path / "pg", pretrain_batch=5, eval_every=4)
    train_pg(cfg, "hpg")
    train_iterations = {e.iteration for e in read_episodes(sorted((tmp_path / "p").glob("rollouts-*.mcap")))
                        if e.planner == "hpg"}
    assert train_iterations == {2, 3}  # the switch is at 2: iterations 0 and 1 collected nothing
    import json

    rows = [json.loads(line) for line in (tmp_path / "p" / "metrics.jsonl").read_text().splitlines()]
    assert [r["phase"] for r in rows] == [PRETRAIN, PRETRAIN, FROZEN, FROZEN]
    # `train curves`: the training attempts' curve holds the collected iterations alone, block means of them
    from hybridgrasp.train import curves

    monkeypatch.setattr(curves, "SMOOTHING", 1)
    summary = curves.plot_runs([tmp_path / "p"], tmp_path / "curves.png")[str(tmp_path / "p")]
    assert summary["training_success"] == {3: rows[2]["train_success"], 4: rows[3]["train_success"]}
    monkeypatch.setattr(curves, "SMOOTHING", 2)
    mean = (rows[2]["train_success"] + rows[3]["train_success"]) / 2
    assert curves.plot_runs([tmp_path / "p"], tmp_path / "curves.png")[str(tmp_path / "p")]["training_success"] \
        == {4: pytest.approx(mean)}
    assert curves.first_collected({"branch_from": str(tmp_path / "p"), "iterations": 4}) == 2  # a branch of it
    assert curves.first_collected({"switch_fraction": 0.5, "iterations": 4}) == 0  # a first phase collected online
    with pytest.raises(UserError, match="32x32"):
        train_pg(tiny(tmp_path / "q", pretrain_batches=tmp_path / "pg",
                      sim=SimConfig(scene=SceneConfig(image_size=48))), "hpg")
    # a branch of it may collect more rounds per online iteration (its first phase's rows are --pretrain-batch's)
    # and credit them with another discount: --frozen-gamma reaches Eq. 7's step after the switch only
    from hybridgrasp.train import hpg

    seen = []
    monkeypatch.setattr(hpg, "pg_step", lambda *a: seen.append((a[3], a[6])) or {"loss": 0.0})
    train_pg(tiny(tmp_path / "r", pretrain_batches=tmp_path / "pg", pretrain_batch=5, eval_every=4, batch=3,
                  frozen_gamma=0.0, branch_from=tmp_path / "p"), "hpg")
    assert seen == [(FROZEN, 0.0), (FROZEN, 0.0)]
    episodes = [e for e in read_episodes(sorted((tmp_path / "r").glob("rollouts-*.mcap"))) if e.planner == "hpg"]
    assert sorted(e.iteration for e in episodes) == [2, 2, 2, 3, 3, 3]
    with pytest.raises(UserError, match="--batch 3"):  # without --pretrain-batch, --batch sizes its first phase
        train_pg(tiny(tmp_path / "s", pretrain_batches=tmp_path / "pg", batch=3, branch_from=tmp_path / "p"), "hpg")


@pytest.mark.slow
def test_frozen_lr_slows_the_heads_after_the_switch_and_survives_resume(tmp_path):
    def head_move(run, **kw):
        """Train to the switch, stop, resume to the end: how far the position head moved after the switch."""
        train_pg(tiny(run, stop_after=2, **kw), "hpg")
        at_switch = weights(run)
        train_pg(tiny(run, resume=True, **kw), "hpg")
        end = weights(run)
        return sum(float((end[k] - at_switch[k]).abs().sum()) for k in end if k.startswith("position_head."))

    default_move = head_move(tmp_path / "d")
    slow_move = head_move(tmp_path / "s", frozen_lr=1e-6)
    assert 0 < slow_move < default_move / 20
    train_pg(tiny(tmp_path / "t", frozen_lr=1e-6), "hpg")
    straight, resumed = weights(tmp_path / "t"), weights(tmp_path / "s")
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)


def _help_options(command: list[str]) -> set[str]:
    import os
    import re
    import subprocess
    import sys

    text = subprocess.run([sys.executable, "-m", "hybridgrasp.cli", *command, "--help"], capture_output=True,
                          text=True, check=True, env={**os.environ, "COLUMNS": "200"}).stdout
    return set(re.findall(r"(--[a-z0-9][a-z0-9.-]*)", text))


@pytest.mark.slow
def test_train_vpg_shows_only_what_applies_to_it():
    hpg, vpg = _help_options(["train", "hpg"]), _help_options(["train", "vpg"])
    assert "--pretrain-batches" in hpg and "--pretrain-batches" not in vpg
    assert {"--recipe", "--branch-from", "--iterations", "--print-config"} <= vpg
    recipe_only = {"--switch-fraction", "--frozen-lr", "--pretrain-batch", "--angle", "--angle-step", "--trust-kl"}
    assert not recipe_only & (hpg | vpg)  # what only recipes set is no option of either


def test_print_config_shows_what_only_recipes_set_and_a_recipe_file_sets_it(tmp_path, capsys):
    from hybridgrasp.cli import main

    assert main(["train", "hpg", "--recipe", "clutter", "--print-config"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["trust_kl"] == 10.0 and shown["angle"] == "vector" and shown["recipe"] == "clutter"
    (tmp_path / "mine.json").write_text(json.dumps({"base": "clutter", "frozen_lr": 1e-6, "iterations": 9}))
    assert main(["train", "hpg", "--recipe", str(tmp_path / "mine.json"), "--iterations", "11", "--print-config"]) == 0
    mine = json.loads(capsys.readouterr().out)
    assert (mine["frozen_lr"], mine["trust_kl"], mine["iterations"]) == (1e-6, 10.0, 11)  # the option wins
    (tmp_path / "bad.json").write_text(json.dumps({"no_such_setting": 1}))
    assert main(["train", "hpg", "--recipe", str(tmp_path / "bad.json"), "--print-config"]) == 2
    assert "no_such_setting is not a setting" in capsys.readouterr().err


@pytest.mark.slow
def test_a_recipe_sets_the_defaults_and_options_override_them(tmp_path, capsys):
    """--recipe ours: its settings are the defaults (shown in --help), an option given beside it wins, the
    run's config names the recipe; an unknown recipe, or ours without its logged first phase, is one line."""
    from hybridgrasp.cli import _config, _match, main
    from hybridgrasp.config import deferred_validation
    from hybridgrasp.train.recipes import RECIPES

    argv = ["train", "hpg", "--recipe", "ours", "--iterations", "7", "--pretrain-batches", str(tmp_path)]
    with deferred_validation():
        cfg = _config(_match(argv), argv[2:])
    assert cfg.recipe == "ours" and cfg.iterations == 7 and cfg.pretrain_batches == str(tmp_path)
    for key, value in RECIPES["ours"].settings:
        if key != "iterations":
            assert getattr(cfg, key) == value, key
    with deferred_validation():
        plain = _config(_match(argv), ["--iterations", "7"])
    assert (plain.recipe, plain.angle, plain.switch_fraction) == ("paper", "tanh", 0.1)
    # the scene's sizes follow the layout given beside a recipe, as without one (a bug trained 1-object "piles")
    for recipe in ("ours", "paper", "clutter"):
        for extra, sizes in (([], (1, 10)), (["--sim.scene.layout", "pile"], (5, 10)),
                             (["--sim.scene.layout", "pile", "--sim.scene.num-objects", "3"], (3, 6))):
            args = [*argv[2:], "--recipe", recipe, *extra]
            with deferred_validation():
                scene = _config(_match(argv), args).sim.scene
            assert (scene.num_objects, scene.max_steps) == sizes, (recipe, extra)
    assert main(["train", "hpg", "--recipe", "chef", "--out", str(tmp_path / "a")]) == 2
    assert "unknown recipe 'chef'" in capsys.readouterr().err
    assert main(["train", "hpg", "--recipe", "ours", "--out", str(tmp_path / "b")]) == 2
    assert "--pretrain-batches" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_the_clutter_recipe_is_ours_with_the_final_sets_schedule_and_one_trust_step(tmp_path):
    """--recipe clutter differs from ours only in what the clutter final set's runs set beside it: 650
    iterations switching at 500 (or after 4 passes over the rows, if later), 8 rounds an online iteration, the
    curve every 50 on 16, and the online phase as one KL 10 step on each grasp's own reward; vpg takes the schedule
    and none of H-PG's own settings."""
    from hybridgrasp.cli import _config, _match
    from hybridgrasp.config import deferred_validation
    from hybridgrasp.train.schedule import switch_iteration

    def resolved(algo, recipe):
        argv = ["train", algo, "--recipe", recipe, "--sim.scene.layout", "pile",
                *(["--pretrain-batches", str(tmp_path)] if algo == "hpg" else [])]
        with deferred_validation():
            return _config(_match(argv), argv[2:])

    clutter, ours = resolved("hpg", "clutter"), resolved("hpg", "ours")
    changed = {k: v for k, v in vars(clutter).items() if v != getattr(ours, k)}
    assert changed == {"recipe": "clutter", "iterations": 650, "switch_fraction": 500 / 650, "batch": 8,
                       "eval_every": 50, "eval_episodes": 16, "trust_kl": 10.0, "frozen_gamma": 0.0,
                       "first_phase_passes": 4.0}
    assert switch_iteration(clutter) == 500
    vpg = resolved("vpg", "clutter")
    assert (vpg.iterations, vpg.batch, vpg.angle) == (650, 8, "vector") and not hasattr(vpg, "trust_kl")


def test_round_level_advantages_and_discounted_returns_by_hand():
    """A round of 4 attempts (fail, success, fail, success) and a single grasp: reward-to-go over the round's
    remaining attempts (Eq. 6), discounted with gamma = 0.5, centred in the frozen phase (Eq. 7)."""
    from hybridgrasp.train.objective import episode_returns

    batch = Batch(np.zeros((5, 2, 2), np.float32), np.zeros(5, int), np.zeros(5), np.array([0.0, 1, 0, 1, 1]),
                  np.array([7, 7, 7, 7, 8]))
    assert advantages(batch, PRETRAIN).tolist() == [2.0, 2.0, 1.0, 1.0, 1.0]
    assert advantages(batch, PRETRAIN, gamma=0.5).tolist() == [0.625, 1.25, 0.5, 1.0, 1.0]
    assert advantages(batch, FROZEN).tolist() == pytest.approx([0.6, 0.6, -0.4, -0.4, -0.4])
    # --baseline step: each return less the mean at its attempt number (first attempts: 2 and 1, mean 1.5)
    assert advantages(batch, FROZEN, baseline="step").tolist() == pytest.approx([0.5, 0, 0, 0, -0.5])
    # --frozen-gamma 0: each attempt's own reward, less the mean at its attempt number (first attempts: 0 and 1)
    assert advantages(batch, FROZEN, gamma=0.0, baseline="step").tolist() == pytest.approx([-0.5, 0, 0, 0, 0.5])
    assert [discount(TrainHPGConfig(gamma=0.9, frozen_gamma=0.0), p) for p in (PRETRAIN, FROZEN)] == [0.9, 0.0]
    assert discount(TrainHPGConfig(gamma=0.9), FROZEN) == 0.9
    with pytest.raises(ValueError, match="frozen_gamma"):
        TrainHPGConfig(frozen_gamma=1.5)
    single = Batch(np.zeros((3, 2, 2), np.float32), np.zeros(3, int), np.zeros(3), np.array([1.0, 0, 1]),
                   np.array([0, 1, 2]))
    assert advantages(single, FROZEN, baseline="step").tolist() == advantages(single, FROZEN).tolist()  # exactly
    # logged rows drawn at random: each row's return over its whole episode, two logs with the same episode ids
    source = np.array(["b", "a", "a", "b", "a", "a"])
    episode = np.array([3, 3, 3, 3, 3, 4])
    step = np.array([1, 2, 0, 0, 1, 0])
    reward = np.array([1.0, 1, 0, 0, 1, 1])
    assert episode_returns(source, episode, step, reward, 1.0).tolist() == [1, 1, 2, 1, 2, 1]
    assert episode_returns(source, episode, step, reward, 0.5).tolist() == [1, 1, 0.75, 0.5, 1.5, 1]
    assert advantages(Batch(*[np.zeros(2)] * 4, np.array([0, 0]), returns=np.array([3.0, 1.0])), PRETRAIN).tolist() \
        == [3.0, 1.0]  # the rows' own returns, not the batch's partial episodes


@pytest.mark.slow
def test_hpg_trains_on_clutter_rounds_and_an_interrupted_iteration_resumes_exactly(tmp_path, monkeypatch):
    """train hpg --sim.scene.layout pile: each iteration's episodes are whole rounds (several attempts), and a
    run killed while collecting an iteration's rounds resumes to the weights of an uninterrupted run."""
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.train import hpg

    pile = SimConfig(scene=SceneConfig(image_size=32, layout="pile", num_objects=3))
    train_pg(tiny(tmp_path / "b", sim=pile, gamma=0.9), "hpg")
    rounds = [e for f in sorted((tmp_path / "b").glob("rollouts-*.mcap")) for e in read_episodes(f, images=False)
              if e.planner == "hpg"]
    assert len(rounds) == 4 * 2 and any(len(e.steps) > 1 for e in rounds) and all(e.layout == "pile" for e in rounds)
    # its evaluations report the GSR and the DR of the greedy rounds, recomputed here from their logs
    evals = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in evals if r["eval_success"] is not None]
    logged = [e for f in sorted((tmp_path / "b").glob("rollouts-*.mcap")) for e in read_episodes(f, images=False)
              if e.planner == "hpg-eval"]
    last = [e for e in logged if e.iteration == evals[-1]["iteration"]]
    assert evals[-1]["eval_dr"] == pytest.approx(sum(len(e.cleared) for e in last) / sum(e.placed for e in last))
    assert evals[-1]["eval_success"] == pytest.approx(sum(e.successes for e in last) / sum(len(e.steps) for e in last))
    assert evals[-1]["eval_attempts"] == sum(len(e.steps) for e in last)
    # the curve's band: the 95 % Wilson interval of each evaluation, as `evaluate` computes it
    from hybridgrasp.evaluate.stats import wilson
    from hybridgrasp.train.curves import interval

    wins = sum(e.successes for e in last)
    assert interval(evals[-1]) == pytest.approx(wilson(wins, evals[-1]["eval_attempts"]))
    header = (tmp_path / "b" / "eval.csv").read_text().splitlines()[0]
    assert header.startswith("iteration,eval_success,eval_attempts,eval_dr")
    calls, real = [], hpg.Batch.of

    def interrupted(episodes):
        calls.append(1)
        if len(calls) == 3:  # iteration 2's rounds are in, its update not yet made
            raise KeyboardInterrupt
        return real(episodes)

    monkeypatch.setattr(hpg.Batch, "of", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_pg(tiny(tmp_path / "a", sim=pile, gamma=0.9), "hpg")
    monkeypatch.setattr(hpg.Batch, "of", real)
    train_pg(tiny(tmp_path / "a", sim=pile, gamma=0.9, resume=True), "hpg")
    resumed, straight = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(resumed[k], straight[k]) for k in straight)


@pytest.mark.slow
def test_trust_kl_holds_the_heads_and_steps_once_on_the_whole_online_phase(tmp_path):
    """--trust-kl: after the switch the online iterations only collect; at the last one the position head moves
    once along the mean gradient over all their batches (read back from closed segments and held since the
    last checkpoint) to the KL asked for, and a run interrupted in its online phase resumes to the same weights
    (experiments/online-gradient-noise checks that it is the step its script takes on the same rounds)."""
    cfg = tiny(tmp_path / "t", trust_kl=0.2, frozen_gamma=0.0, baseline="step", batch=4)
    train_pg(cfg, "hpg")
    first, final = weights(tmp_path / "t" / "first-phase"), weights(tmp_path / "t")
    assert all(torch.equal(final[k], v) for k, v in first.items() if not k.startswith("position_head"))
    assert any(not torch.equal(final[k], v) for k, v in first.items() if k.startswith("position_head."))
    rows = [json.loads(line) for line in (tmp_path / "t" / "metrics.jsonl").read_text().splitlines()]
    assert "loss" not in rows[2] and rows[3]["trust_batches"] == 2 and rows[3]["trust_attempts"] == 8
    assert rows[3]["trust_reached_kl"] == pytest.approx(0.2, rel=1e-3)
    train_pg(tiny(tmp_path / "r", trust_kl=0.2, frozen_gamma=0.0, baseline="step", batch=4, stop_after=3), "hpg")
    train_pg(tiny(tmp_path / "r", trust_kl=0.2, frozen_gamma=0.0, baseline="step", batch=4, resume=True), "hpg")
    assert all(torch.equal(weights(tmp_path / "r")[k], v) for k, v in final.items())
    with pytest.raises(ValueError, match="trust_kl"):
        TrainHPGConfig(trust_kl=0.0)
