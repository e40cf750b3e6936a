"""The FANUC LR Mate 200iD (--robot lrmate200id): reach, camera clearance, failures and bad folders."""

from __future__ import annotations

import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.sim import GraspEnv, SimConfig
from hybridgrasp.sim.arm import ARM_URDF, ROBOT_DIR_ENV, load_arm, tool_down
from hybridgrasp.sim.config import ArmConfig
from hybridgrasp.sim.objects import ObjectSet
from hybridgrasp.sim.world import BinWorld

ARM = Path(__file__).resolve().parents[3] / "shared" / "fanuc_lrmate200id"
needs_arm = pytest.mark.skipif(not (ARM / ARM_URDF).is_file(), reason="../shared/fanuc_lrmate200id is not here")


def arm_config(**arm) -> SimConfig:
    return SimConfig(robot="lrmate200id", robot_dir=ARM, arm=ArmConfig(**arm))


@pytest.fixture
def empty_arm_world():
    world = BinWorld(arm_config(), ObjectSet("none", ()))
    world.reset(np.random.default_rng(0), ())
    yield world
    world.close()


@pytest.mark.slow
@needs_arm
def test_ik_reaches_every_corner_of_the_grasp_area_within_2_mm(empty_arm_world):
    world = empty_arm_world
    arm, cfg = world.gripper, world.config
    h = cfg.scene.grasp_half_extent
    low = cfg.motion.floor_clearance
    high = 0.15 + cfg.motion.lift_height  # above the tallest object's descent start, plus the lift
    for x in (-h, 0.0, h):
        for y in (-h, 0.0, h):
            for yaw in (-math.pi / 2, -math.pi / 4, 0.0, math.pi / 3):
                column = arm.plan_column(x, y, yaw, low, high)
                assert column is not None, (x, y, yaw)
                for z, q in zip(column.z, column.q, strict=True):
                    assert np.all(q >= arm.lower - 1e-9) and np.all(q <= arm.upper + 1e-9)
                    arm._set_joints(q)
                    where, orientation = arm.tcp_pose()
                    assert np.linalg.norm(where - (x, y, z)) <= 0.002, (x, y, z, yaw)
                    down = np.array(world.p.getMatrixFromQuaternion(orientation)).reshape(3, 3)[:, 2]
                    assert down[2] < -math.cos(math.radians(1.0))  # tool z points down within 1 degree
                    closing = np.array(world.p.getMatrixFromQuaternion(orientation)).reshape(3, 3)[:, 0]
                    # the jaw line is the asked yaw, or its half turn (the jaws are symmetric)
                    assert abs(closing[0] * math.sin(yaw) - closing[1] * math.cos(yaw)) < 0.02


def test_tool_down_quaternion_points_z_down_with_x_at_yaw():
    import pybullet as pb

    for yaw in (-1.2, 0.0, 0.7):
        m = np.array(pb.getMatrixFromQuaternion(tool_down(yaw))).reshape(3, 3)
        np.testing.assert_allclose(m[:, 2], [0, 0, -1], atol=1e-12)
        np.testing.assert_allclose(m[:, 0], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)


@pytest.mark.slow
@needs_arm
def test_the_arm_never_appears_in_the_depth_image(objects):
    seed = 5
    arm_env = GraspEnv(objects, robot="lrmate200id", robot_dir=ARM)
    floating_env = GraspEnv(objects, SimConfig())
    try:
        depth_arm, info = arm_env.reset(seed=seed)
        depth_floating, _ = floating_env.reset(seed=seed)
        # Same scene, same picture: the parked arm adds not one pixel (the floating gripper waits above the
        # camera, so its image is the bin alone).
        np.testing.assert_array_equal(depth_arm, depth_floating)
        world = arm_env.world
        for _ in range(2):  # after a grasp the arm is parked again before the next image
            v, u = np.argwhere(info["segmentation"] >= 0)[0] if (info["segmentation"] >= 0).any() else (64, 64)
            _, _, _, _, info = arm_env.step({"position": int(v) * depth_arm.shape[1] + int(u),
                                             "angle": np.array([0.3], np.float32)})
            cam = world.camera
            seg = world.p.getCameraImage(cam.intrinsics.width, cam.intrinsics.height, cam.view_matrix(),
                                         cam.projection_matrix(), renderer=world.p.ER_TINY_RENDERER)[4]
            assert world.gripper.body not in set(np.unique(np.asarray(seg)) & ((1 << 24) - 1))
    finally:
        arm_env.close()
        floating_env.close()


@needs_arm
def test_an_unreachable_grasp_fails_cleanly_with_its_reason():
    env = GraspEnv("builtin", replace(arm_config(), arm=ArmConfig(base_x=-1.2)))  # 1.2 m away: out of reach
    try:
        depth, _ = env.reset(seed=3)
        h, w = depth.shape
        _, reward, terminated, _, info = env.step({"position": (h // 2) * w + w // 2,
                                                   "angle": np.array([0.0], np.float32)})
        assert reward == 0.0 and terminated
        assert info["failure"] == "unreachable"
        assert info["object"] is None
        # and the next episode runs normally
        env.reset(seed=4)
    finally:
        env.close()


@needs_arm
def test_an_unreachable_grasp_is_logged_with_its_reason(tmp_path):
    from hybridgrasp.logs.reader import read_episodes

    out = tmp_path / "far.mcap"
    code = main(["collect", "--policy", "oracle", "--episodes", "2", "--robot", "lrmate200id", "--robot-dir",
                 str(ARM), "--sim.arm.base-x", "-1.2", "--out", str(out), "--no-progress"])
    assert code == 0
    steps = [s for e in read_episodes(out, images=False) for s in e.steps]
    assert [s.failure for s in steps] == ["unreachable", "unreachable"]


@needs_arm
@pytest.mark.slow
def test_oracle_grasps_with_the_arm_and_same_seed_same_outcome(tmp_path):
    from hybridgrasp.logs.reader import read_episodes

    outs = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.mcap"
        code = main(["collect", "--policy", "oracle", "--episodes", "4", "--objects", "builtin", "--seed", "11",
                     "--robot", "lrmate200id", "--robot-dir", str(ARM), "--out", str(out), "--no-progress"])
        assert code == 0
        outs.append([(e.seed, s.success, s.failure, s.world) for e in read_episodes(out, images=("depth",))
                     for s in e.steps])
    assert outs[0] == outs[1]
    assert sum(success for _, success, _, _ in outs[0]) >= 2  # the oracle's grasps work on the arm too
    env = read_episodes(tmp_path / "a.mcap", images=False)
    assert next(iter(env)).env["robot"] == "lrmate200id"  # the log says which robot ran it


@needs_arm
@pytest.mark.parametrize("damage, message", [
    ("no-urdf", "has no lrmate200id.urdf"),
    ("bad-xml", "is not valid URDF"),
    ("no-joint", "has no revolute joint 'joint_4'"),
    ("no-mesh", "which is not in"),
    ("no-tool", "has no 'tool0' link"),
])
def test_a_malformed_robot_folder_is_a_one_line_error(tmp_path, capsys, damage, message):
    folder = tmp_path / "arm"
    shutil.copytree(ARM, folder)
    urdf = folder / ARM_URDF
    text = urdf.read_text()
    if damage == "no-urdf":
        urdf.unlink()
    elif damage == "bad-xml":
        urdf.write_text(text[: len(text) // 2])
    elif damage == "no-joint":
        urdf.write_text(text.replace('name="joint_4"', 'name="joint_four"'))
    elif damage == "no-mesh":
        (folder / "meshes" / "collision" / "link_3.stl").unlink()
    elif damage == "no-tool":
        urdf.write_text(text.replace('"tool0"', '"tool_zero"'))
    load_arm.cache_clear()
    with pytest.raises(UserError, match=message):
        load_arm(folder)
    code = main(["bench", "sim", "--robot", "lrmate200id", "--robot-dir", str(folder), "--episodes", "1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message.split("'")[0] in err and len(err.splitlines()) == 1


def test_a_missing_robot_folder_is_a_one_line_error(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(ROBOT_DIR_ENV, raising=False)
    for args, message in ((["--robot-dir", str(tmp_path / "nowhere")], "does not exist"),
                          ([], ROBOT_DIR_ENV)):
        code = main(["collect", "--robot", "lrmate200id", *args, "--episodes", "1", "--out",
                     str(tmp_path / "x.mcap"), "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and message in err and len(err.splitlines()) == 1
        assert not (tmp_path / "x.mcap").exists()  # nothing half-made is left behind
    assert main(["bench", "sim", "--robot", "ur5"]) == 2
    assert "robot must be one of" in capsys.readouterr().err
