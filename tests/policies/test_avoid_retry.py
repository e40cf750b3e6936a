"""--avoid-retries: after a failed grasp, a greedy plan that would grasp there again takes its map's best grasp
elsewhere, and a sampled one draws again from its map outside the disc."""

import dataclasses
import math
from itertools import pairwise

import numpy as np
import pytest

from hybridgrasp.cli import main
from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.errors import UserError
from hybridgrasp.logs.reader import read_episodes
from hybridgrasp.logs.records import is_retry
from hybridgrasp.policies.base import AVOID_RADIUS, GraspPlan, avoid_retry
from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.sim.grasp import Grasp
from hybridgrasp.sim.world import make_camera

CAMERA = make_camera(SimConfig())
DEPTH = np.full(CAMERA.shape, 0.6, dtype=np.float32)
RADIUS = AVOID_RADIUS / CAMERA.metres_per_pixel(0.6)  # about 6.5 px at the default 128 px image


def plan_of(cells: dict[tuple[int, int], tuple[float, float]]) -> GraspPlan:
    """A greedy plan from maps holding a (probability, angle) at each given (u, v), a little elsewhere."""
    probability = np.full(CAMERA.shape, 1e-6, dtype=np.float32)
    angles = np.zeros(CAMERA.shape, dtype=np.float32)
    for (u, v), (p, a) in cells.items():
        probability[v, u], angles[v, u] = p, a
    v, u = np.unravel_index(int(probability.argmax()), probability.shape)
    return GraspPlan(Grasp(int(u), int(v), float(angles[v, u])), probability, angles)


def test_a_grasp_where_one_just_failed_moves_to_the_best_grasp_outside_the_disc():
    assert 6 < RADIUS < 7
    failed = Grasp(60, 60, 0.3)
    plan = plan_of({(60, 60): (0.5, 0.3), (61, 61): (0.3, 0.35), (64, 64): (0.25, -1.2), (66, 60): (0.2, 0.1),
                    (67, 60): (0.1, 0.7), (20, 90): (0.05, -1.0)})
    moved = avoid_retry(plan, failed, DEPTH, CAMERA)
    assert (moved.grasp.u, moved.grasp.v, moved.grasp.angle) == (67, 60, pytest.approx(0.7))
    assert moved.position_probability is plan.position_probability and moved.angle is plan.angle
    assert moved.source == plan.source


def test_the_disc_is_measured_at_the_depth_seen_at_the_failed_grasp():
    failed = Grasp(60, 60, 0.3)
    plan = plan_of({(60, 60): (0.5, 0.3), (66, 60): (0.2, 0.1), (90, 90): (0.1, 0.0)})
    assert avoid_retry(plan, failed, DEPTH, CAMERA).grasp.u == 90
    far = np.full(CAMERA.shape, 0.6 * 1.2 * RADIUS / 6, dtype=np.float32)  # 6 px are more than the radius there
    assert avoid_retry(plan, failed, far, CAMERA).grasp.u == 66


@pytest.mark.parametrize("case", ["elsewhere", "no maps", "not its best pixel", "nothing else"])
def test_plans_that_are_no_retry_or_that_their_maps_do_not_explain_are_kept(case):
    failed = Grasp(60, 60, 0.3)
    plan = plan_of({(60, 60): (0.5, 0.3), (66, 60): (0.1, 0.3)})
    if case == "elsewhere":
        plan = plan_of({(90, 30): (0.5, 0.3)})
    elif case == "no maps":
        plan = GraspPlan(plan.grasp)
    elif case == "not its best pixel":  # the heuristic's highest point where it finds no ridge
        plan = GraspPlan(Grasp(66, 60, 0.3), plan.position_probability, plan.angle)
    else:
        plan = GraspPlan(plan.grasp, np.where(plan.position_probability > 0.4, 1.0, 0.0), plan.angle)
    assert avoid_retry(plan, failed, DEPTH, CAMERA) is plan


@pytest.mark.slow
def test_a_sampled_plan_draws_again_outside_the_disc_keeping_its_angle_noise():
    failed = Grasp(60, 60, 0.3)
    cells = {(60, 60): (0.4, 0.3), (62, 60): (0.2, 0.0), (80, 60): (0.3, 1.4), (20, 90): (0.1, -0.5)}
    greedy = plan_of(cells)
    outside = greedy.position_probability.astype(np.float64).copy()
    v, u = np.indices(CAMERA.shape)
    outside[np.hypot(u - 60, v - 60) < RADIUS] = 0.0
    outside /= outside.sum()
    # drawn at (61, 60), where the map reads angle 0, at 0.3 (noise +0.3): each redraw lands outside the disc, in
    # proportion to the map there, at the map's angle plus the same +0.3 (wrapped onto [-pi/2, pi/2))
    plan = GraspPlan(Grasp(61, 60, 0.3), greedy.position_probability, greedy.angle, sampled=True)
    counts = {}
    rng = np.random.default_rng(0)
    for _ in range(2000):
        moved = avoid_retry(plan, failed, DEPTH, CAMERA, rng)
        assert moved.sampled and np.hypot(moved.grasp.u - 60, moved.grasp.v - 60) >= RADIUS
        want = (greedy.angle[moved.grasp.v, moved.grasp.u] + 0.3 + math.pi / 2) % math.pi - math.pi / 2
        assert moved.grasp.angle == pytest.approx(want, abs=1e-6)
        counts[moved.grasp.u, moved.grasp.v] = counts.get((moved.grasp.u, moved.grasp.v), 0) + 1
    assert counts[80, 60] / 2000 == pytest.approx(outside[60, 80], abs=0.03)  # 0.3 of the 0.4 left
    assert counts[20, 90] / 2000 == pytest.approx(outside[90, 20], abs=0.03)
    # a sampled plan outside the disc is kept, whether or not it is the map's best; one inside needs the rng
    assert avoid_retry(dataclasses.replace(plan, grasp=Grasp(20, 90, 0.0)), failed, DEPTH, CAMERA, rng).grasp == \
        Grasp(20, 90, 0.0)
    with pytest.raises(ValueError, match="rng"):
        avoid_retry(plan, failed, DEPTH, CAMERA)
    # the same greedy plan takes the best pixel outside instead
    best = avoid_retry(greedy, failed, DEPTH, CAMERA).grasp
    assert (best.u, best.v, best.angle) == (80, 60, pytest.approx(1.4))


@pytest.mark.slow
def test_sampled_rounds_draw_each_grasp_after_a_failure_through_the_rule(tmp_path, monkeypatch):
    """collect --sample --avoid-retries: every grasp after a failure goes through avoid_retry as a sampled plan,
    with the round's rng, and none of those lands in the failed grasp's disc; without the flag none does."""
    from hybridgrasp.collect import rollout
    from hybridgrasp.policies import hpg
    from hybridgrasp.policies.checkpoint import save_weights

    save_weights(tmp_path / "hpg", hpg.HybridActor().state_dict(), {"architecture": hpg.ARCHITECTURE, "sigma": 0.1})
    sim = SimConfig(scene=SceneConfig(image_size=32, layout="pile", num_objects=3))
    camera = make_camera(sim)
    calls, real = [], rollout.avoid_retry

    def counted(plan, failed, depth, camera, rng=None):
        calls.append((plan.sampled, rng is not None))
        return real(plan, failed, depth, camera, rng)

    monkeypatch.setattr(rollout, "avoid_retry", counted)
    runs = {}
    for avoid in (False, True):
        out = tmp_path / f"{avoid}.mcap"
        collect(CollectConfig(out=out, policy="hpg", checkpoint=tmp_path / "hpg", sample=True, episodes=3,
                              seed=5, avoid_retries=avoid, progress=False, sim=sim))
        runs[avoid] = list(read_episodes(out))
        if not avoid:
            assert calls == []
    after = [(b, s) for e in runs[True] for b, s in pairwise(e.steps) if not b.success]
    assert after and calls == [(True, True)] * len(after)
    for b, s in after:
        radius = AVOID_RADIUS / camera.metres_per_pixel(float(s.depth[b.grasp.v, b.grasp.u]))
        assert math.hypot(s.grasp.u - b.grasp.u, s.grasp.v - b.grasp.v) >= radius


def image_retry(step, failed) -> bool:
    """Whether ``step``'s grasp is one avoid_retry moves, on the depth it was planned on."""
    radius = AVOID_RADIUS / CAMERA.metres_per_pixel(float(step.depth[failed.v, failed.u]))
    return math.hypot(step.grasp.u - failed.u, step.grasp.v - failed.v) < radius


@pytest.mark.slow
def test_rounds_go_on_as_before_up_to_the_retry_they_avoid(tmp_path):
    """The heuristic's pile rounds with and without --avoid-retries: the same attempts until the first failed
    grasp its plain round tried again, which the other round does not; the rounds without one bit for bit."""
    sim = SimConfig(scene=SceneConfig(layout="pile"))
    runs = {}
    for avoid in (False, True):
        out = tmp_path / f"{avoid}.mcap"
        collect(CollectConfig(out=out, policy="heuristic", objects="random-train", episodes=4, seed=60000,
                              avoid_retries=avoid, progress=False, sim=sim))
        runs[avoid] = list(read_episodes(out))
    moved = 0
    for plain, avoided in zip(runs[False], runs[True], strict=True):
        t = next((t for t, (b, s) in enumerate(pairwise(plain.steps), 1) if not b.success and image_retry(s, b.grasp)),
                 None)
        same = len(plain.steps) if t is None else t
        for a, b in zip(plain.steps[:same], avoided.steps[:same], strict=True):
            assert (a.grasp, a.success) == (b.grasp, b.success)
            assert np.array_equal(a.depth, b.depth)
        if t is None:
            assert len(avoided.steps) == len(plain.steps)
            continue
        moved += 1
        assert avoided.steps[t].grasp != plain.steps[t].grasp
        assert not image_retry(avoided.steps[t], avoided.steps[t - 1].grasp)
        assert np.array_equal(avoided.steps[t].depth, plain.steps[t].depth)
    assert moved >= 1  # these four rounds hold a retry to avoid
    retries = {k: sum(is_retry(s, b) for e in v for b, s in pairwise(e.steps)) for k, v in runs.items()}
    assert retries[True] < retries[False]


def test_avoid_retries_where_it_would_change_nothing_is_a_one_line_error(tmp_path, capsys):
    base = ["evaluate", "--trials", "1", "--seeds", "1", "--avoid-retries", "--out", str(tmp_path / "e")]
    assert main([*base, "--policy", "heuristic"]) == 2  # single objects: one grasp an episode
    err = capsys.readouterr().err.strip()
    assert "pile and packed rounds" in err and "\n" not in err


@pytest.mark.slow
def test_logs_of_another_protocol_are_not_reused_or_resumed(tmp_path):
    sim = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=2))
    log = tmp_path / "h.mcap"
    collect(CollectConfig(out=log, policy="heuristic", episodes=1, progress=False, sim=sim))
    with pytest.raises(UserError, match="avoid_retries"):
        collect(CollectConfig(out=log, policy="heuristic", episodes=2, progress=False, sim=sim, avoid_retries=True,
                              resume=True))
    from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate

    cfg = EvaluateConfig(policy=("heuristic",), trials=(1,), seeds=1, out=tmp_path / "e", progress=False, sim=sim)
    evaluate(cfg)
    with pytest.raises(UserError, match="avoid_retries=False, not True"):
        evaluate(EvaluateConfig(policy=("heuristic",), trials=(1,), seeds=1, out=tmp_path / "e", progress=False,
                                sim=sim, avoid_retries=True))
