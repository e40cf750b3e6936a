import math

import numpy as np
import pytest

from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.sim.camera import Camera, CameraIntrinsics, jaw_direction_world, world_yaw
from hybridgrasp.sim.objects import ObjectSet
from hybridgrasp.sim.world import BinWorld, make_camera


@pytest.fixture
def camera() -> Camera:
    return make_camera(SimConfig())


def test_intrinsics_from_fov_match_hand_computation():
    k = CameraIntrinsics.from_fov(128, 128, 45.0)
    assert k.fx == pytest.approx(64 / math.tan(math.radians(22.5)))
    assert k.fy == k.fx
    assert (k.cx, k.cy) == (64.0, 63.0)  # TinyRenderer's principal point, measured below


def test_pixel_world_pixel_round_trip_within_half_a_pixel(camera):
    vs, us = np.mgrid[0:128:7, 0:128:5]
    for depth in (0.3, 0.55, 0.625):
        world = camera.pixel_to_world(us, vs, np.full(us.shape, depth))
        u2, v2, d2 = camera.world_to_pixel(world)
        assert np.abs(u2 - us).max() < 0.5 and np.abs(v2 - vs).max() < 0.5
        assert np.allclose(d2, depth)


def test_centre_pixel_looks_straight_down(camera):
    point = camera.pixel_to_world(64.0, 63.0, 0.625)
    assert np.allclose(point, [0.0, 0.0, 0.0])


def test_image_axes_follow_the_documented_convention(camera):
    # +u runs along world +x, +v along world -y.
    u, v, _ = camera.world_to_pixel(np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]))
    assert u[0] > camera.intrinsics.cx and v[0] == pytest.approx(camera.intrinsics.cy)
    assert v[1] < camera.intrinsics.cy and u[1] == pytest.approx(camera.intrinsics.cx)


def test_angle_convention_maps_image_direction_to_world_yaw():
    # phi = pi/2 points along +v, which is world -y; the gripper yaw is -phi.
    assert np.allclose(jaw_direction_world(math.pi / 2), [0.0, -1.0], atol=1e-12)
    assert np.allclose(jaw_direction_world(0.0), [1.0, 0.0])
    yaw = world_yaw(0.3)
    assert np.allclose([math.cos(yaw), math.sin(yaw)], jaw_direction_world(0.3))


def test_linearize_inverts_the_opengl_depth_buffer(camera):
    n, f = camera.near, camera.far
    z = np.array([0.2, 0.5, 0.625])
    zbuf = (1 / n - 1 / z) / (1 / n - 1 / f)
    assert np.allclose(camera.linearize(zbuf), z, atol=1e-6)


@pytest.mark.parametrize("size", [64, 128, 100])
@pytest.mark.parametrize(("centre", "half"), [((0.08, -0.05), 0.02), ((-0.12, 0.1), 0.031), ((0.0, 0.0), 0.0173)])
def test_box_at_known_position_shows_at_predicted_pixel_and_depth(size, centre, half):
    world = BinWorld(SimConfig(scene=SceneConfig(image_size=size)), ObjectSet("none", ()))
    try:
        world.reset(np.random.default_rng(0), ())
        p = world.p
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3)
        visual = p.createVisualShape(p.GEOM_BOX, halfExtents=[half] * 3)
        body = p.createMultiBody(0, shape, visual, [centre[0], centre[1], half])
        world.bodies, world.names = [body], ["box"]
        frame = world.render()
        u, v, depth = world.camera.world_to_pixel(np.array([centre[0], centre[1], 2 * half]))
        # The top face is the set of pixels at the top's depth; its centre projects to the predicted pixel.
        vs, us = np.nonzero((frame.segmentation == 0) & (np.abs(frame.depth - depth) < 1e-3))
        assert len(us) > 10
        # Pixels whose centre lies on the face are exactly those seen at the face's depth (up to the
        # rasteriser's rounding of centres within 0.05 px of an edge); a half-pixel shift would fail this.
        k = world.camera.intrinsics
        side = k.fx * 2 * half / depth
        for seen, centre_px in ((us, u), (vs, v)):
            lo, hi = centre_px - side / 2, centre_px + side / 2
            assert math.ceil(lo - 0.05) <= seen.min() <= math.ceil(lo + 0.05)
            assert math.floor(hi - 0.05) <= seen.max() <= math.floor(hi + 0.05)
        assert abs(us.mean() - u) < 0.5 and abs(vs.mean() - v) < 0.5
        assert frame.depth[round(float(v)), round(float(u))] == pytest.approx(depth, abs=1e-3)
        assert frame.depth.dtype == np.float32
        # The bare floor reads the camera height.
        assert frame.depth[size // 2, size // 12] == pytest.approx(0.625, abs=1e-3)
    finally:
        world.close()
