"""The grasp heuristic of Zeng et al. (2018, visual pushing and grasping), the paper's section 5.2 baseline.

For each of 16 rotations the height map is rotated, shifted by about half the gripper opening both ways
along the image u axis, and the pixels that stand more than 2 cm above both shifted copies are marked:
a ridge narrow enough to fit between the jaws. The marks are box-blurred, rotated back, and the best pixel
over all rotations is the grasp; its rotation gives phi. See docs/heuristic.md for our choices.
"""

from __future__ import annotations

import cv2
import numpy as np

from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, check_depth, normalise, register
from hybridgrasp.sim.grasp import Grasp, wrap_angle

NUM_ROTATIONS = 16
RIDGE_HEIGHT = 0.02


def _rotate(image: np.ndarray, degrees: float) -> np.ndarray:
    h, w = image.shape
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), degrees, 1.0)
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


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
        check_depth(depth, self.camera)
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
