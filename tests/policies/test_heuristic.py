"""The Zeng et al. heuristic on synthetic height maps with known answers."""

import math

import cv2
import numpy as np
import pytest

from hybridgrasp.policies.base import PlannerContext, make_planner
from hybridgrasp.policies.heuristic import NUM_ROTATIONS, heuristic_maps
from hybridgrasp.sim import SimConfig
from hybridgrasp.sim.world import make_camera


def bar(angle: float, size=128, length=40, width=6, height=0.03, centre=(70, 60)) -> np.ndarray:
    """A height map (metres) holding one bar along image direction ``angle`` (from +u towards +v)."""
    h = np.zeros((size, size), np.float32)
    dx, dy = math.cos(angle) * length / 2, math.sin(angle) * length / 2
    p0 = (round(centre[0] - dx), round(centre[1] - dy))
    p1 = (round(centre[0] + dx), round(centre[1] + dy))
    cv2.line(h, p0, p1, color=height, thickness=width)
    return h


def angle_gap(a: float, b: float) -> float:
    """Smallest difference between two jaw-line angles (modulo pi)."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


@pytest.mark.parametrize("bar_angle", [0.0, math.pi / 4, math.pi / 2, -math.pi / 3, 2.0])
def test_jaws_close_across_a_narrow_bar(bar_angle):
    config = SimConfig()
    planner = make_planner("heuristic", PlannerContext(make_camera(config), config.gripper))
    depth = (0.625 - bar(bar_angle)).astype(np.float32)
    plan = planner.plan(depth, np.random.default_rng(0))
    assert bar(bar_angle)[plan.grasp.v, plan.grasp.u] > 0  # on the bar
    # The jaws close across the bar, never along it: the shifted copies must fall off both of its sides.
    assert angle_gap(plan.grasp.angle, bar_angle) > math.pi / NUM_ROTATIONS + 1e-6
    # Its angle is one of the 16 rotations (8 distinct jaw lines).
    assert min(angle_gap(plan.grasp.angle, k * 2 * math.pi / NUM_ROTATIONS) for k in range(8)) < 1e-6
    assert plan.position_probability.sum() == pytest.approx(1.0, abs=1e-5)


def test_object_wider_than_the_jaws_scores_nothing():
    wide = np.zeros((128, 128), np.float32)
    wide[30:90, 30:90] = 0.05  # 60 px across, the jaws reach 11 px each way
    score, _ = heuristic_maps(wide, shift=11, blur=11)
    # Only the corners are narrow enough (for diagonal jaws); nothing deeper than one jaw reach inside is.
    assert score[30 + 11 + 6: 90 - 11 - 6, 30 + 11 + 6: 90 - 11 - 6].max() == 0.0
    assert score[30:90, 30:90].max() > score[60, 60] == 0.0


def test_ridge_must_stand_two_centimetres_above_both_sides():
    low = bar(0.0, height=0.015)
    score, _ = heuristic_maps(low, shift=11, blur=11)
    assert score.max() == 0.0
    score, _ = heuristic_maps(bar(0.0, height=0.025), shift=11, blur=11)
    assert score.max() > 0.0


def test_flat_bin_falls_back_to_the_highest_point():
    config = SimConfig()
    planner = make_planner("heuristic", PlannerContext(make_camera(config), config.gripper))
    depth = np.full((128, 128), 0.625, np.float32)
    depth[10, 20] = 0.62
    plan = planner.plan(depth, np.random.default_rng(0))
    assert (plan.grasp.u, plan.grasp.v, plan.grasp.angle) == (20, 10, 0.0)


OPENCV4_ROTATIONS = "d3b51cb73d9def9c7debcf987c3f14b8d895ccdf3a1d253448d781c4a01d4f24"
"""sha256 of OpenCV 4.14.0's ``warpAffine(img, getRotationMatrix2D(centre, d, 1), INTER_NEAREST, zero border)``
over the images and angles of the test below (computed with that release). OpenCV 5 gives another digest."""


def test_rotation_is_opencv4s_nearest_neighbour_to_the_bit_whichever_opencv_is_installed():
    """The heuristic's maps, and every log and number measured with them, are OpenCV 4's: its rotation is ours,
    not the installed warpAffine's (OpenCV 5 rounds the source pixel differently)."""
    import hashlib

    from hybridgrasp.policies.heuristic import _rotate

    rng = np.random.default_rng(7)
    digest = hashlib.sha256()
    for shape in ((128, 128), (97, 131)):
        image = rng.random(shape).astype(np.float32)
        for degrees in [k * 22.5 for k in range(16)] + [-k * 22.5 for k in range(1, 16)] + [10.0]:
            turned = _rotate(image, degrees)
            assert turned.dtype == np.float32 and turned.shape == shape
            digest.update(turned.tobytes())
    assert digest.hexdigest() == OPENCV4_ROTATIONS
    square = rng.random((128, 128)).astype(np.float32)
    assert np.array_equal(_rotate(square, 90.0), np.rot90(square))  # a quarter turn moves no pixel off the grid
    assert np.array_equal(_rotate(square, 0.0), square)


def test_maps_of_a_cluttered_height_map_are_those_measured_with_opencv4():
    """The score and angle maps to the bit (rotation and box blur), as OpenCV 4.14.0 gave them before the rotation
    was ours: what keeps the logs, and the numbers in docs/results.md, reproducible across OpenCV releases."""
    import hashlib

    rng = np.random.default_rng(11)
    height = np.zeros((128, 128), np.float32)
    for _ in range(12):  # boxes of random sizes and heights: ridges at every angle, edges and corners
        u, v, a, b = rng.integers(5, 110, 2).tolist() + rng.integers(3, 25, 2).tolist()
        height[v:v + b, u:u + a] = np.maximum(height[v:v + b, u:u + a], rng.uniform(0.01, 0.08))
    score, angle = heuristic_maps(height, shift=11, blur=11)
    assert score.max() > 0 and len(np.unique(angle[score > 0])) > 4
    assert hashlib.sha256(score.tobytes() + angle.tobytes()).hexdigest() == (
        "fd4330e9f71e9883f0fd30e9d089b089a1cd584b692b3b73152ae5367aa39e97")
