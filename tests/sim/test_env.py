import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig
from hybridgrasp.sim.env import action_to_grasp


def act(position: int, angle: float) -> dict:
    return {"position": position, "angle": np.array([angle], dtype=np.float32)}


@pytest.fixture(scope="module")
def env():
    e = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=64)))
    yield e
    e.close()


def test_check_env_passes(env):
    check_env(env, skip_render_check=True)


def test_registered_with_gymnasium(objects):
    e = gymnasium.make("hybridgrasp/Grasp-v0", objects=objects)
    try:
        obs, info = e.reset(seed=3)
        assert obs.shape == (128, 128) and obs.dtype == np.float32
        assert e.action_space["position"].n == 128 * 128
        assert info["objects"][0] in e.unwrapped.object_set.names
    finally:
        e.close()


def test_same_seed_same_depth_bit_for_bit_and_same_outcome(env):
    obs_a, _ = env.reset(seed=11)
    centre = int(np.argmin(obs_a))
    result_a = env.step(act(centre, 0.4))
    obs_b, _ = env.reset(seed=11)
    result_b = env.step(act(centre, 0.4))
    assert obs_a.tobytes() == obs_b.tobytes()
    assert result_a[0].tobytes() == result_b[0].tobytes()
    assert result_a[1] == result_b[1]
    assert result_a[4]["grasp_world"] == result_b[4]["grasp_world"]
    assert result_a[4]["failure"] == result_b[4]["failure"]


def test_different_seeds_give_different_scenes(env):
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    assert a.tobytes() != b.tobytes()


def test_single_object_episode_ends_after_one_grasp_with_info(env):
    env.reset(seed=5)
    _, reward, terminated, truncated, info = env.step(act(0, 0.0))
    assert terminated and not truncated
    assert reward == 0.0 and info["success"] is False
    assert info["failure"] in {"missed", "slipped", "collided"}
    assert set(info["grasp_world"]) == {"x", "y", "z", "yaw"}
    assert len(info["episode_objects"]) == 1


def test_multi_object_episode_truncates_at_max_steps():
    e = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=48, num_objects=2, max_steps=2)))
    try:
        e.reset(seed=0)
        assert len(e.world.names) == 2
        _, _, terminated, truncated, _ = e.step(act(0, 0.0))  # a corner pixel: a certain miss
        assert not terminated and not truncated
        _, _, terminated, truncated, _ = e.step(act(0, 0.0))
        assert truncated and not terminated
    finally:
        e.close()


def test_multi_object_success_removes_the_object():
    from hybridgrasp.policies.base import PlannerContext, make_planner

    e = GraspEnv("builtin", SimConfig(scene=SceneConfig(num_objects=2, max_steps=6)))
    oracle = make_planner("oracle", PlannerContext(e.camera, e.config.gripper))
    try:
        for seed in range(6):
            obs, info = e.reset(seed=seed)
            plan = oracle.plan(obs, np.random.default_rng(0), segmentation=info["segmentation"])
            _, reward, _, _, info = e.step(act(plan.grasp.index(obs.shape[1]), plan.grasp.angle))
            if reward == 1.0:
                assert len(info["objects"]) == 1 and len(e.world.bodies) == 1
                return
        pytest.fail("the oracle lifted nothing in 6 two-object scenes")
    finally:
        e.close()


@pytest.mark.parametrize(
    ("action", "field"),
    [
        (act(-1, 0.0), "position"),
        (act(64 * 64, 0.0), "position"),
        ({"position": 1.5, "angle": np.array([0.0], np.float32)}, "position"),
        (act(0, math.nan), "angle"),
        (act(0, 2.0), "angle"),
        ({"position": 0, "angle": np.array([0.0, 0.1], np.float32)}, "angle"),
        ({"position": 0, "angle": np.array([1], np.int64)}, "angle"),
        ({"position": 0}, "position"),
    ],
)
def test_bad_actions_raise_value_error_naming_the_field(env, action, field):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=field):
        env.step(action)


def test_action_to_grasp_uses_row_major_index():
    g = action_to_grasp(act(2 * 64 + 5, 0.25), 64, 64)
    assert (g.u, g.v) == (5, 2)
    assert g.angle == pytest.approx(0.25)
