"""The grasp heuristic of Zeng et al. (2018, visual pushing and grasping), the paper's section 5.2 baseline.

For each of 16 rotations the height map is rotated, shifted by about half the gripper opening both ways
along the image u axis, and the pixels that stand more than 2 cm above both shifted copies are marked:
a ridge narrow enough to fit between the jaws. The marks are box-blurred, rotated back, and the best pixel
over all rotations is the grasp; its rotation gives phi. See docs/heuristic.md for our choices.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, check_depth, normalise, register
from hybridgrasp.sim.grasp import Grasp, wrap_angle

NUM_ROTATIONS = 16
RIDGE_HEIGHT = 0.02


AB_BITS = 10
"""OpenCV 4's fixed-point precision of warpAffine's source coordinates: 1/1024 px."""


@functools.lru_cache(maxsize=64)
def _rotation_source(h: int, w: int, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel of an ``h`` x ``w`` image turned by ``degrees`` about its centre, the flat index of the
    source pixel it takes (nearest neighbour), and whether it has one (outside the source: zero fill).

    This is OpenCV 4's ``warpAffine(..., INTER_NEAREST)`` of ``getRotationMatrix2D(centre, degrees, 1)`` to the
    bit: the inverse map's per-row offsets and per-column steps each rounded to 1/1024 px, half a pixel added,
    then floored. OpenCV 5 rounds differently (a different pixel on about 1 % of edges); our heuristic's maps,
    and every log and number measured with them, stay those of OpenCV 4 whichever is installed."""
    alpha, beta = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    m = [alpha, beta, (1 - alpha) * cx - beta * cy, -beta, alpha, beta * cx + (1 - alpha) * cy]
    d = m[0] * m[4] - m[1] * m[3]
    d = 1.0 / d if d != 0 else 0.0
    a11, a12, a21, a22 = m[4] * d, -m[1] * d, -m[3] * d, m[0] * d  # inverted as warpAffine inverts it
    b1, b2 = -a11 * m[2] - a12 * m[5], -a21 * m[2] - a22 * m[5]
    scale, half = 1 << AB_BITS, 1 << (AB_BITS - 1)
    rows, cols = np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64)
    x = (np.rint((a12 * rows + b1) * scale).astype(np.int64)[:, None] + half
         + np.rint(a11 * cols * scale).astype(np.int64)[None, :]) >> AB_BITS
    y = (np.rint((a22 * rows + b2) * scale).astype(np.int64)[:, None] + half
         + np.rint(a21 * cols * scale).astype(np.int64)[None, :]) >> AB_BITS
    inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    return np.where(inside, y * w + x, 0), inside


def _rotate(image: np.ndarray, degrees: float) -> np.ndarray:
    """``image`` turned by ``degrees`` (counter-clockwise as displayed) about its centre, nearest neighbour,
    zero-filled (``_rotation_source``)."""
    source, inside = _rotation_source(*image.shape, float(degrees))
    return np.where(inside, image.reshape(-1)[source], 0).astype(image.dtype, copy=False)


def _shift_u(image: np.ndarray, pixels: int) -> np.ndarray:
    """``image`` moved ``pixels`` along +u, zero-filled (scipy.ndimage.shift with order 0)."""
    out = np.zeros_like(image)
    if pixels > 0:
        out[:, pixels:] = image[:, :-pixels]
    elif pixels < 0:
        out[:, :pixels] = image[:, -pixels:]
    else:
        out[:] = image
    return out


def heuristic_maps(height: np.ndarray, shift: int, blur: int) -> tuple[np.ndarray, np.ndarray]:
    """Score and angle maps of the heuristic for a height map (metres above the table)."""
    height = height.astype(np.float32)
    scores = np.zeros((NUM_ROTATIONS, *height.shape), dtype=np.float32)
    for k in range(NUM_ROTATIONS):
        degrees = k * 360.0 / NUM_ROTATIONS
        rotated = _rotate(height, degrees)
        ridge = ((rotated - _shift_u(rotated, -shift) > RIDGE_HEIGHT)
                 & (rotated - _shift_u(rotated, shift) > RIDGE_HEIGHT)).astype(np.float32)
        ridge = cv2.blur(ridge, (blur, blur), borderType=cv2.BORDER_CONSTANT)
        scores[k] = _rotate(ridge, -degrees)
    best = scores.argmax(axis=0)
    # cv2 turns the image by +theta as displayed, so the rotated u axis is direction theta (u towards v).
    angles = wrap_angle(np.radians(best * 360.0 / NUM_ROTATIONS)).astype(np.float32)
    return scores.max(axis=0), angles


class HeuristicPlanner(Planner):
    """Deterministic: the best ridge pixel over 16 rotations (rng is unused)."""

    name = "heuristic"

    def __init__(self, context: PlannerContext) -> None:
        self.camera = context.camera
        table_depth = context.camera.position[2]
        half_open = context.gripper.max_opening / 2
        self.shift = max(1, round(half_open / context.camera.metres_per_pixel(table_depth)))
        self.blur = 2 * (self.shift // 2) + 1

    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The score and angle maps of a depth image."""
        return heuristic_maps(self.camera.position[2] - depth, self.shift, self.blur)

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        return self.choose(depth, *self.maps(depth))

    def choose(self, depth: np.ndarray, score: np.ndarray, angles: np.ndarray) -> GraspPlan:
        """The plan from the maps: the best ridge pixel, or where there is no ridge the highest point."""
        height = self.camera.position[2] - depth
        if score.max() > 0:
            v, u = np.unravel_index(int(score.argmax()), score.shape)
        else:  # no ridge at all: the highest point, jaws along u
            v, u = np.unravel_index(int(height.argmax()), height.shape)
            angles = np.zeros_like(angles)
        grasp = Grasp(int(u), int(v), float(angles[v, u]))
        return GraspPlan(grasp, normalise(score), angles)


@register("heuristic")
def _heuristic(context: PlannerContext) -> HeuristicPlanner:
    return HeuristicPlanner(context)


__all__ = ["HeuristicPlanner", "heuristic_maps"]
