"""``search``: privileged look-ahead, a measured ceiling for clutter removal rather than a baseline.

It proposes grasps (the heuristic's best ridges, then, object by object from the least occluded, the mask
pixel nearest the centroid and the highest one at four jaw angles), tries each in the simulator itself (the
environment's probe puts the bin back after each) and executes the first that lifted an object. Where none
did, it executes the heuristic's own grasp. What it cannot clear, no planner choosing among those grasps can.
"""

from __future__ import annotations

import math

import numpy as np

from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, Probe, check_depth, normalise, register
from hybridgrasp.policies.heuristic import HeuristicPlanner
from hybridgrasp.policies.reference import least_occluded_first, nearest_centroid, principal_angle
from hybridgrasp.sim.grasp import Grasp, Tried, wrap_angle

MAX_PROBES = 48
"""At most this many grasps are tried per image."""
RIDGES = 8
"""The heuristic's best ridge pixels tried first (each at least half the jaws' opening from the others)."""
TURNS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2)
"""Jaw angles tried at each object pixel, from across the object's major axis."""


def ridge_peaks(score: np.ndarray, radius: int, count: int) -> list[tuple[int, int]]:
    """The ``count`` best pixels (v, u) of a score map with a positive score, each more than ``radius`` pixels
    from the better ones (greedy non-maximum suppression)."""
    score = score.astype(np.float64).copy()
    vs, us = np.indices(score.shape)
    peaks = []
    while len(peaks) < count and score.max() > 0:
        v, u = np.unravel_index(int(score.argmax()), score.shape)
        peaks.append((int(v), int(u)))
        score[(vs - v) ** 2 + (us - u) ** 2 <= radius ** 2] = 0.0
    return peaks


def object_grasps(depth: np.ndarray, segmentation: np.ndarray) -> list[Grasp]:
    """For each visible object, the least occluded first (the largest among equals), its mask pixel nearest
    the centroid and its highest pixel, each at the angles of ``TURNS``."""
    grasps = []
    for index in least_occluded_first(segmentation, depth):
        vs, us = np.nonzero(segmentation == index)
        centre = nearest_centroid(us, vs)
        top = int(np.argmin(depth[vs, us]))
        across = principal_angle(us, vs) + math.pi / 2 if len(us) > 1 else 0.0
        for i in dict.fromkeys((centre, top)):
            grasps += [Grasp(int(us[i]), int(vs[i]), float(wrap_angle(across + t))) for t in TURNS]
    return grasps


class SearchPlanner(Planner):
    """Tries up to ``MAX_PROBES`` proposed grasps in the simulator and executes the first that succeeds (the
    heuristic's grasp where none does); needs the segmentation and the environment's probe."""

    name = "search"

    def __init__(self, context: PlannerContext) -> None:
        self.camera = context.camera
        self.heuristic = HeuristicPlanner(context)
        self.probe: Probe | None = None

    def bind_probe(self, probe: Probe) -> None:
        self.probe = probe

    def candidates(self, depth: np.ndarray, segmentation: np.ndarray) -> list[Grasp]:
        """The grasps to try, in order, without repeats; the heuristic's own first."""
        h = self.heuristic
        score, angles = h.maps(depth)
        first = h.choose(depth, score, angles).grasp
        ridges = [Grasp(u, v, float(angles[v, u])) for v, u in ridge_peaks(score, h.shift, RIDGES)]
        return list(dict.fromkeys([first, *ridges, *object_grasps(depth, segmentation)]))[:MAX_PROBES]

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        check_depth(depth, self.camera)
        if segmentation is None or segmentation.shape != depth.shape:
            raise ValueError("the search planner needs the segmentation mask of the depth image")
        if self.probe is None:
            raise ValueError("the search planner tries grasps in the simulator: run it in collect or evaluate "
                             "(or bind an environment's probe first)")
        candidates, tried = self.candidates(depth, segmentation), []
        for grasp in candidates:
            tried.append(Tried(grasp, self.probe(grasp).success))
            if tried[-1].success:
                break
        chosen = tried[-1].grasp if tried[-1].success else candidates[0]
        score = np.zeros(depth.shape, dtype=np.float32)
        score[chosen.v, chosen.u] = 1.0
        return GraspPlan(chosen, normalise(score), tried=tuple(tried))


@register("search")
def _search(context: PlannerContext) -> SearchPlanner:
    return SearchPlanner(context)
