"""The structured-light sensor model: Nguyen et al.'s noise at its size, quantised disparity, shadows on the side
away from the projector, steep surfaces missing; off by default; deterministic per seed."""

import numpy as np
import pytest

from hybridgrasp.sim import sensor
from hybridgrasp.sim.config import DepthNoise, SceneConfig, SimConfig

FX = 162.0  # the 128 px top-down camera's focal length (43 degrees)


def test_off_by_default_and_validated():
    assert not DepthNoise().enabled and DepthNoise(sensor="kinect").enabled
    with pytest.raises(ValueError, match="sensor"):
        DepthNoise(sensor="realsense-d999")


def test_a_flat_floor_reads_nguyens_axial_noise_on_the_quantised_depths():
    floor = np.full((128, 128), 0.625, dtype=np.float32)
    noisy = sensor.kinect(floor, FX, np.random.default_rng(0)).astype(np.float64)
    assert not np.isnan(noisy).any()  # a flat floor faces the camera: nothing missing
    axial = 0.0012 + 0.0019 * (0.625 - 0.4) ** 2
    step = 0.625 ** 2 / (sensor.FOCAL_PX * sensor.BASELINE) * sensor.SUBPIXEL
    assert np.std(noisy - 0.625) == pytest.approx(np.hypot(axial, step / np.sqrt(12)), rel=0.08)
    steps = sensor.FOCAL_PX * sensor.BASELINE / noisy / sensor.SUBPIXEL
    assert np.allclose(steps, np.rint(steps), atol=1e-4)  # every depth is one a disparity step gives
    assert len(np.unique(noisy.round(7))) < 40  # a few dozen levels, not a continuum


def test_the_projector_shadow_falls_on_the_side_away_from_it():
    scene = np.full((64, 128), 0.625, dtype=np.float32)
    scene[:, 60:80] = 0.525  # a block 10 cm tall, columns 60-79
    shadow = sensor.projector_shadow(scene, FX)
    width = FX * sensor.BASELINE * (1 / 0.525 - 1 / 0.625)  # 2.8 px
    left = shadow[:, :60].sum(axis=1)
    assert np.all(left == int(np.floor(width - 0.5))) or np.all(np.abs(left - width) <= 1)
    assert shadow[:, 57:60].any() and not shadow[:, :50].any()  # beside the block's -u edge only
    assert not shadow[:, 60:].any()  # not on the block, not on the projector's side
    noisy = sensor.kinect(scene, FX, np.random.default_rng(1))
    assert np.isnan(noisy[:, 50:60]).mean() > 0.15 and np.isnan(noisy[:, 80:90]).mean() < 0.02


def test_steep_surfaces_return_nothing_and_gentle_ones_do():
    u = np.arange(128, dtype=np.float64)
    metres = u * 0.625 / FX

    def ramp(degrees):
        rise = np.tan(np.radians(degrees)) * (metres - metres[64]).clip(0, None)
        return np.tile(0.625 - rise.clip(0, 0.2), (32, 1))

    assert np.isnan(sensor.kinect(ramp(85).astype(np.float32), FX, np.random.default_rng(2))[:, 66:70]).mean() > 0.5
    gentle = sensor.kinect(ramp(30).astype(np.float32), FX, np.random.default_rng(2))
    assert not np.isnan(gentle).any()


@pytest.mark.slow
def test_one_seed_one_image_and_the_env_renders_holes_the_planners_fill():
    from hybridgrasp.policies.base import PlannerContext, make_planner
    from hybridgrasp.sim.env import GraspEnv

    config = SimConfig(scene=SceneConfig(layout="pile", depth_noise=DepthNoise(sensor="kinect")))
    images = []
    for _ in range(2):
        env = GraspEnv("random-test", config=config)
        try:
            depth, _ = env.reset(seed=160000)
            images.append(depth)
            planner = make_planner("heuristic", PlannerContext(env.camera, env.config.gripper))
            plan = planner.plan(depth, np.random.default_rng(0))
            g = plan.grasp
            assert 0 <= g.u < depth.shape[1] and 0 <= g.v < depth.shape[0] and np.isfinite(g.angle)  # holes filled
            action = {"position": g.v * depth.shape[1] + g.u, "angle": np.array([g.angle], dtype=np.float32)}
            _, reward, _, _, _ = env.step(action)
            assert reward in (0.0, 1.0)
        finally:
            env.close()
    assert np.isnan(images[0]).any()  # shadows beside the pile
    np.testing.assert_array_equal(images[0], images[1])
    clean = GraspEnv("random-test", config=SimConfig(scene=SceneConfig(layout="pile")))
    try:
        depth, _ = clean.reset(seed=160000)
    finally:
        clean.close()
    seen = ~np.isnan(images[0])
    assert 0 < np.abs(images[0][seen] - depth[seen]).mean() < 0.004
