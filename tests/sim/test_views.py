"""Any calibrated camera: its view reprojected into the planners' top-down image matches the top-down render where
both see, a grasp comes back in both frames, and `hybridgrasp plan` does it all from files."""

import json
import math

import cv2
import numpy as np
import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig
from hybridgrasp.sim.camera import CameraIntrinsics
from hybridgrasp.sim.config import ViewConfig
from hybridgrasp.sim.views import CameraModel, grasp_poses, load_camera, reproject

TILT = math.radians(30)
EYE = (0.0, -0.8 * math.sin(TILT), 0.8 * math.cos(TILT))  # 0.8 m from the bin centre, 30 degrees off vertical


@pytest.fixture(scope="module")
def pile():
    env = GraspEnv("random-test", SimConfig(scene=SceneConfig(layout="pile")))
    depth, _ = env.reset(seed=160000)
    view = CameraModel.looking_at(CameraIntrinsics.from_fov(640, 480, 60.0), EYE, (0, 0, 0))
    yield env, depth, view, env.world.render_view(view)
    env.close()


def test_the_top_down_camera_reprojects_onto_itself_exactly(pile):
    env, depth, _, _ = pile
    assert np.array_equal(reproject(depth, CameraModel.from_camera(env.camera), env.camera), depth)


def test_a_tilted_rgbd_view_matches_the_top_down_render_where_both_see(pile):
    """640 x 480, 60 degrees vertical field of view, 0.8 m away, 30 degrees off vertical: median error at most
    2 mm on the pixels both see; the holes (what it cannot see behind the objects) are a minority."""
    env, depth, view, tilted = pile
    top = reproject(tilted, view, env.camera)
    seen = np.isfinite(top)
    assert np.median(np.abs(top[seen] - depth[seen])) <= 0.002
    assert 0.02 < 1 - seen.mean() < 0.3


def test_lens_distortion_is_undone(pile):
    """The same view through a plumb_bob lens (the image warped as that lens would): undistorted, it reprojects
    as the ideal one does."""
    env, depth, view, tilted = pile
    k, dist = view.intrinsics, np.array([-0.35, 0.12, 0.002, -0.003, 0.0])  # a wide-angle lens's barrel
    matrix = np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])
    # the image that lens takes: its pixel x shows what the ideal camera shows at undistort(x)
    grid = np.stack(np.meshgrid(np.arange(k.width), np.arange(k.height)), -1).reshape(-1, 1, 2).astype(np.float64)
    ideal = cv2.undistortPoints(grid, matrix, dist, P=matrix).reshape(k.height, k.width, 2).astype(np.float32)
    warped = cv2.remap(np.nan_to_num(tilted, nan=0.0), ideal[..., 0], ideal[..., 1], cv2.INTER_NEAREST)
    lens = CameraModel(k, view.pose, tuple(dist))
    top = reproject(np.where(warped > 0, warped, np.nan).astype(np.float32), lens, env.camera)
    seen = np.isfinite(top)
    assert np.median(np.abs(top[seen] - depth[seen])) <= 0.002
    naive = reproject(np.where(warped > 0, warped, np.nan).astype(np.float32), view, env.camera)
    on = (env.camera.position[2] - depth > 0.01) & seen & np.isfinite(naive)  # the objects' pixels

    def error(image):
        return np.abs(image[on] - depth[on]).mean()

    assert error(top) < 0.002 and error(naive) > 1.5 * error(top)  # ignoring the lens moves the objects


def test_a_grasp_comes_back_in_the_bin_and_the_camera_frame(pile):
    env, depth, view, _ = pile
    poses = grasp_poses(64, 60, 0.3, float(depth[60, 64]), env.camera, view, 0.085)
    b, c = np.array(poses["bin"].position), np.array(poses["camera"].position)
    assert np.allclose(view.pose[:3, :3] @ c + view.pose[:3, 3], b)
    assert np.allclose(b, env.camera.pixel_to_world(64, 60, float(depth[60, 64])))
    rb, rc = np.array(poses["bin"].rotation), np.array(poses["camera"].rotation)
    assert np.allclose(rb[:, 2], [0, 0, -1]) and np.allclose(rb[:2, 0], [math.cos(0.3), -math.sin(0.3)])
    assert np.allclose(view.pose[:3, :3] @ rc, rb)


@pytest.mark.slow
def test_the_simulator_places_its_camera_anywhere_and_the_planners_see_the_reprojection():
    env = GraspEnv("random-test", SimConfig(scene=SceneConfig(layout="pile", view=ViewConfig(position=EYE))))
    depth, _ = env.reset(seed=160000)
    assert depth.shape == (128, 128) and 0.02 < np.isnan(depth).mean() < 0.3
    from hybridgrasp.policies.base import PlannerContext, make_planner

    plan = make_planner("heuristic", PlannerContext(env.camera, env.config.gripper)).plan(depth, None)
    _, reward, *_ = env.step({"position": plan.grasp.index(128), "angle": np.array([plan.grasp.angle], np.float32)})
    assert reward in (0.0, 1.0)
    env.close()


@pytest.mark.slow
def test_plan_reads_a_depth_png_and_a_camera_file_and_answers_in_both_frames(pile, tmp_path, capsys):
    env, depth, view, tilted = pile
    k = view.intrinsics
    png, cam = tmp_path / "depth.png", tmp_path / "camera.json"
    cv2.imwrite(str(png), np.nan_to_num(tilted * 1000, nan=0).round().astype(np.uint16))
    cam.write_text(json.dumps({"width": k.width, "height": k.height, "K": [k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1],
                               "D": [0, 0, 0, 0, 0], "distortion_model": "plumb_bob",
                               "pose": view.pose.reshape(-1).tolist()}))
    assert main(["plan", str(png), "--camera", str(cam), "--policy", "heuristic"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"pixel", "angle", "score", "bin", "camera", "png", "holes"}
    b, c = np.array(out["bin"]["position"]), np.array(out["camera"]["position"])
    assert np.allclose(view.pose[:3, :3] @ c + view.pose[:3, 3], b, atol=1e-6)
    assert abs(b[0]) < 0.25 and abs(b[1]) < 0.25 and 0 <= b[2] < 0.3  # in the bin
    assert (tmp_path / "depth.plan.png").stat().st_size > 5000
    np.save(tmp_path / "depth.npy", tilted)
    assert main(["plan", str(tmp_path / "depth.npy"), "--camera", str(cam), "--policy", "heuristic"]) == 0
    assert json.loads(capsys.readouterr().out)["pixel"] == out["pixel"]  # millimetres lose nothing that matters


def test_a_grasp_planner_loads_once_and_plans_each_image_as_plan_grasp_would(pile, monkeypatch):
    import hybridgrasp as hg
    from hybridgrasp.policies import base

    env, depth, view, tilted = pile
    made = []
    make = base.make_planner
    monkeypatch.setattr(base, "make_planner", lambda *a, **k: made.append(a[0]) or make(*a, **k))
    planner = hg.GraspPlanner("heuristic", view)
    plans = [planner.plan(tilted), planner.plan(np.flipud(np.fliplr(tilted)).copy())]
    assert made == ["heuristic"]
    assert plans[0]["pixel"] != plans[1]["pixel"] and plans[0]["load_seconds"] == plans[1]["load_seconds"]
    once = hg.plan_grasp(tilted, view, "heuristic")
    assert (once["pixel"], once["angle"], once["bin"]) == (plans[0]["pixel"], plans[0]["angle"], plans[0]["bin"])


def test_bad_camera_files_and_images_are_one_line(tmp_path, capsys):
    cam = tmp_path / "c.json"
    cam.write_text(json.dumps({"width": 640, "height": 480, "K": [1, 0, 0, 0, 1, 0, 0, 0, 1]}))
    with pytest.raises(UserError, match="no 'pose'"):
        load_camera(cam)
    cam.write_text(json.dumps({"width": 640, "height": 480, "K": [1] * 9, "pose": [[2, 0, 0, 0]] * 4}))
    with pytest.raises(UserError, match="rotation"):
        load_camera(cam)
    cv2.imwrite(str(tmp_path / "eight.png"), np.zeros((10, 10), np.uint8))
    for argv, text in ((["plan", str(tmp_path / "eight.png")], "16-bit"), (["plan", str(tmp_path / "none.png")],
                                                                            "does not exist")):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and text in err[0]
