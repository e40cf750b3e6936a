"""Clutter scenes and rounds (groundwork of the clutter benchmark): pile and packed layouts, the round's
end on an empty bin, K consecutive failures and T attempts, lost objects, and GSR / DR by hand."""

import math

import numpy as np
import pytest

from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig
from hybridgrasp.sim.grasp import GraspOutcome

pytestmark = pytest.mark.slow


def act(index: int, angle: float = 0.0) -> dict:
    return {"position": index, "angle": np.array([angle], np.float32)}


@pytest.mark.parametrize("layout", ["pile", "packed"])
def test_a_seed_fixes_the_whole_scene_and_seeds_differ(layout):
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, layout=layout)))
    try:
        assert env.config.scene.num_objects == 5 and env.config.scene.max_steps == 10
        a, info = env.reset(seed=3)
        b, _ = env.reset(seed=3)
        c, _ = env.reset(seed=4)
        assert np.array_equal(a, b) and not np.array_equal(a, c)
        assert len(info["objects"]) + len(info["lost"]) + len(info["left_out"]) == 5
        assert set(info["outside"]) <= set(info["objects"])  # counted, still in play
    finally:
        env.close()


def test_packed_objects_start_a_gap_apart_and_upright():
    from hybridgrasp.sim.layouts import PACKED_GAP, _upright, packed_poses
    from hybridgrasp.sim.objects import load_object_set

    specs = load_object_set("builtin").objects
    poses = packed_poses(SceneConfig(layout="packed"), [s.urdf for s in specs], np.random.default_rng(0))
    placed = [(p[0][:2], _upright(s.urdf)[1]) for s, p in zip(specs, poses, strict=True) if p is not None]
    assert len(placed) >= 5
    for i, (a, ra) in enumerate(placed):
        for b, rb in placed[i + 1:]:
            assert math.dist(a, b) >= ra + rb + PACKED_GAP - 1e-9


def test_a_round_ends_after_k_consecutive_failures_or_t_attempts():
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, layout="pile", max_failures=2)))
    try:
        env.reset(seed=1)
        _, _, terminated, truncated, _ = env.step(act(0))  # a corner pixel: a certain miss
        assert not (terminated or truncated)
        _, _, terminated, truncated, _ = env.step(act(0))
        assert truncated and not terminated and env.failures == 2
    finally:
        env.close()
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, layout="pile", max_failures=9,
                                                          max_steps=3)))
    try:
        env.reset(seed=1)
        ends = [env.step(act(0))[3] for _ in range(3)]
        assert ends == [False, False, True]
    finally:
        env.close()


def test_an_empty_bin_ends_the_round_and_a_knocked_out_object_is_lost(monkeypatch):
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, layout="packed", num_objects=3)))
    try:
        _, info = env.reset(seed=2)
        world = env.world
        assert len(world.names) >= 2
        world.p.resetBasePositionAndOrientation(world.bodies[0], [0.6, 0.0, 0.05], [0, 0, 0, 1])  # out of the bin
        gone = world.names[0]
        _, _, terminated, truncated, info = env.step(act(0))
        assert gone in info["lost"] and gone not in info["objects"]
        last = world.names[-1]
        while len(world.names) > 1:
            world.remove(0)
        success = GraspOutcome(True, None, (0.0, 0.0, 0.1), 0.0, last, None)
        monkeypatch.setattr(world, "execute", lambda grasp, depth: success)
        _, reward, terminated, truncated, info = env.step(act(0))
        assert reward == 1.0 and terminated and not truncated and info["cleared"] == (last,)
    finally:
        env.close()


def test_an_object_at_rest_outside_the_grasp_area_is_counted_and_stays_in_play():
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, layout="packed", num_objects=2)))
    try:
        env.reset(seed=5)
        world = env.world
        world.p.resetBasePositionAndOrientation(world.bodies[0], [0.21, 0.0, 0.05], [0, 0, 0, 1])  # by a wall
        world.settle()
        assert world.remove_lost() == [] and world.outside_grasp_area() == [world.names[0]]
    finally:
        env.close()


def test_gsr_and_dr_against_hand_counted_rounds():
    """Two rounds: 5 placed, 3 cleared in 4 attempts; 4 placed (1 left out of 5), 1 cleared in 3 attempts,
    1 lost: GSR 4/7, DR 4/9, 7/4 attempts per cleared object; a single-object episode does not count."""
    from hybridgrasp.logs import Episode, Step
    from hybridgrasp.logs.records import clutter_metrics, clutter_per_object
    from hybridgrasp.sim import Grasp

    def steps(outcomes):
        return tuple(Step(t, Grasp(1, 1, 0.0), "policy", float(ok), ok, None, None, (), (0, 0, 0, 0), 1.0)
                     for t, ok in enumerate(outcomes))

    pile = {"scene": {"layout": "pile"}}
    rounds = [Episode(0, 1, ("a", "b", "c", "d", "e"), steps([1, 1, 0, 1]), env=pile, cleared=("a", "b", "c")),
              Episode(1, 2, ("a", "b", "c", "d", "e"), steps([0, 1, 0]), env=pile, cleared=("d",), lost=("e",),
                      left_out=("a",)),
              Episode(2, 3, ("a",), steps([1]), env={"scene": {"layout": "single"}})]
    m = clutter_metrics(rounds)
    assert (m["rounds"], m["attempts"], m["placed"], m["cleared"], m["lost"]) == (2, 7, 9, 4, 1)
    assert m["gsr"] == pytest.approx(4 / 7) and m["dr"] == pytest.approx(4 / 9)
    assert m["attempts_per_cleared"] == pytest.approx(7 / 4)
    # by place in the round, the rounds' outcomes: 1st (1, 0), 2nd (1, 1), 3rd (0, 0), 4th (1); after a failure:
    # the first round's 4th and the second's 2nd, both succeeded; after a success: the first round's 2nd (1) and
    # 3rd (0), the second's 3rd (0)
    assert m["by_attempt"] == [[1, 2], [2, 2], [0, 2], [1, 1], [0, 0]]
    assert (m["after_failure_successes"], m["after_failure"]) == (2, 2)
    assert (m["after_success_successes"], m["after_success"]) == (1, 3)
    assert clutter_metrics(rounds[2:]) is None
    rows = clutter_per_object(rounds)
    assert rows["a"]["placed"] == 1 and rows["a"]["cleared"] == 1 and rows["e"]["dr"] == 0.0
    assert rows["(none)"]["attempts"] == 7 and rows["(none)"]["gsr"] == pytest.approx(4 / 7)


def test_a_retry_is_the_grasp_after_a_failure_at_its_place_and_jaw_line():
    """One round, tool centres and yaws by hand: fail at A; A again 5 mm off with the jaw line turned by pi
    (the same line: a retry), failed; B, 3 cm away (not a retry), failed; B turned 0.5 rad (not a retry),
    succeeded; B again after that success (not a retry: nothing failed); so 3 attempts after a failure, 1 retry,
    0 of it succeeded."""
    import math
    from itertools import pairwise

    from hybridgrasp.logs import Episode, Step
    from hybridgrasp.logs.records import clutter_metrics, is_retry, retry_text
    from hybridgrasp.sim import Grasp

    worlds = [(0.0, 0.0, 0.1, 0.3), (0.005, 0.0, 0.1, 0.3 + math.pi), (0.03, 0.0, 0.1, 0.3), (0.03, 0.0, 0.1, 0.8),
              (0.03, 0.0, 0.1, 0.8)]
    outcomes = [0, 0, 0, 1, 1]
    steps = tuple(Step(t, Grasp(1, 1, 0.0), "policy", float(ok), bool(ok), None, None, (), w, 1.0)
                  for t, (w, ok) in enumerate(zip(worlds, outcomes, strict=True)))
    assert [is_retry(s, b) for b, s in pairwise(steps)] == [True, False, False, False]
    m = clutter_metrics([Episode(0, 1, ("a", "b"), steps, env={"scene": {"layout": "pile"}}, cleared=("a", "b"))])
    assert (m["after_failure"], m["retries"], m["retry_successes"]) == (3, 1, 0)
    assert retry_text(m) == "1 retries of a failed grasp (0 succeeded) of 3 attempts after a failure"


@pytest.mark.parametrize(("flag", "value", "field"), [("--sim.scene.num-objects", "0", "num_objects"),
                                                      ("--sim.scene.layout", "heap", "layout"),
                                                      ("--sim.scene.max-failures", "0", "max_failures")])
def test_bad_clutter_values_are_one_line_errors(tmp_path, capsys, flag, value, field):
    from hybridgrasp.cli import main

    assert main(["collect", "--out", str(tmp_path / "x.mcap"), flag, value]) == 2
    err = capsys.readouterr().err
    assert field in err and err.count("\n") == 1
