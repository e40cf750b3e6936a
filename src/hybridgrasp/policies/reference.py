"""Reference planners, not the paper's baselines: ``random`` and ``oracle`` bound what a planner can do, and
``highest`` is clutter removal's simplest baseline (GIGA's SHAF: the top of the pile)."""

from __future__ import annotations

import math

import numpy as np

from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, check_depth, normalise, register
from hybridgrasp.sim.grasp import ANGLE_HIGH, ANGLE_LOW, Grasp, wrap_angle


class RandomPlanner(Planner):
    """A uniform pixel over the whole image and a uniform angle."""

    name = "random"

    def __init__(self, context: PlannerContext) -> None:
        self.camera = context.camera

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        h, w = depth.shape
        index = int(rng.integers(h * w))
        grasp = Grasp.from_index(index, float(rng.uniform(ANGLE_LOW, ANGLE_HIGH)), w)
        return GraspPlan(grasp, np.full((h, w), 1.0 / (h * w), dtype=np.float32))


def principal_angle(us: np.ndarray, vs: np.ndarray) -> float:
    """Image angle of the major principal axis of a pixel set."""
    pts = np.stack([us, vs], axis=1).astype(np.float64)
    pts -= pts.mean(axis=0)
    _, vecs = np.linalg.eigh(pts.T @ pts / max(len(pts), 1))
    major = vecs[:, 1]
    return math.atan2(major[1], major[0])


OCCLUSION_STEP = 0.005
"""``oracle``: a neighbouring object's pixel this many metres nearer the camera than an object's edge pixel
counts as lying on top of it there."""


def occluded_fraction(segmentation: np.ndarray, depth: np.ndarray, index: int) -> float:
    """Of the edge pixels of object ``index``'s visible mask, the fraction that border another object lying
    higher there: 0 for an object on top of its neighbours, near 1 for one buried under them."""
    import cv2

    mask = segmentation == index
    edge = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0).astype(bool)
    others = (segmentation >= 0) & ~mask
    above = np.zeros_like(mask)
    for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        seg_n = np.roll(segmentation >= 0, (dv, du), axis=(0, 1)) & np.roll(others, (dv, du), axis=(0, 1))
        above |= seg_n & (np.roll(depth, (dv, du), axis=(0, 1)) < depth - OCCLUSION_STEP)
    return float((edge & above).sum() / max(int(edge.sum()), 1))


def least_occluded_first(segmentation: np.ndarray, depth: np.ndarray) -> list[int]:
    """The visible objects' indices, the least occluded first (``occluded_fraction`` to 2 decimals), the
    largest among equals."""
    ids, counts = np.unique(segmentation[segmentation >= 0], return_counts=True)
    if len(ids) == 1:
        return [int(ids[0])]
    occluded = [round(occluded_fraction(segmentation, depth, int(i)), 2) for i in ids]
    return [int(ids[k]) for k in sorted(range(len(ids)), key=lambda k: (occluded[k], -counts[k]))]


class OraclePlanner(Planner):
    """Privileged: reads the segmentation mask and picks the least occluded visible object (the one whose
    edge borders the fewest pixels of a higher neighbour; the largest among equals; with one object in the
    bin, that object), grasps its mask pixel nearest its centroid with the jaws closing across its principal
    axis."""

    name = "oracle"

    def __init__(self, context: PlannerContext) -> None:
        self.camera = context.camera

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        if segmentation is None or segmentation.shape != depth.shape:
            raise ValueError("the oracle planner needs the segmentation mask of the depth image")
        order = least_occluded_first(segmentation, depth)
        if not order:
            h, w = depth.shape
            return GraspPlan(Grasp(w // 2, h // 2, 0.0))
        pick = order[0]
        mask = segmentation == pick
        vs, us = np.nonzero(mask)
        k = nearest_centroid(us, vs)
        angle = float(wrap_angle(principal_angle(us, vs) + math.pi / 2))
        score = np.zeros(depth.shape, dtype=np.float32)
        score[vs[k], us[k]] = 1.0
        return GraspPlan(Grasp(int(us[k]), int(vs[k]), angle), normalise(score),
                         np.where(mask, angle, 0.0).astype(np.float32))


def nearest_centroid(us: np.ndarray, vs: np.ndarray) -> int:
    """The index of the mask pixel (``us[i]``, ``vs[i]``) nearest the mask's centroid."""
    return int(np.argmin((us - us.mean()) ** 2 + (vs - vs.mean()) ** 2))


TOP_BAND = 0.015
"""``highest``: the pixels within this many metres of the top make the local patch its jaws close across."""


class HighestPointPlanner(Planner):
    """The highest point in the image (the top of the pile, after a 5 x 5 median filter so a lone noisy pixel
    cannot win), the jaws closing across the major axis of the connected patch within TOP_BAND of it."""

    name = "highest"

    def __init__(self, context: PlannerContext) -> None:
        self.camera = context.camera

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        import cv2

        depth = check_depth(depth, self.camera)
        smooth = cv2.medianBlur(depth, 5)
        v, u = np.unravel_index(int(np.argmin(smooth)), depth.shape)
        band = (smooth <= smooth[v, u] + TOP_BAND).astype(np.uint8)
        _, labels = cv2.connectedComponents(band)
        vs, us = np.nonzero(labels == labels[v, u])
        angle = float(wrap_angle(principal_angle(us, vs) + math.pi / 2)) if len(us) > 1 else 0.0
        floor = float(np.max(smooth))
        score = normalise(np.clip(floor - smooth, 0.0, None))  # taller is likelier, as the planner reads it
        return GraspPlan(Grasp(int(u), int(v), angle), score, np.full(depth.shape, angle, np.float32))


@register("highest")
def _highest(context: PlannerContext) -> HighestPointPlanner:
    return HighestPointPlanner(context)


@register("random")
def _random(context: PlannerContext) -> RandomPlanner:
    return RandomPlanner(context)


@register("oracle")
def _oracle(context: PlannerContext) -> OraclePlanner:
    return OraclePlanner(context)
