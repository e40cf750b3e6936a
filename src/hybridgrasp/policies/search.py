"""``search``: privileged look-ahead, a measured ceiling for clutter removal rather than a baseline.

It proposes grasps (the heuristic's best ridges, then, object by object from the least occluded, the mask
pixel nearest the centroid and the highest one at four jaw angles), tries each in the simulator itself (the
environment's probe puts the bin back after each) and executes the first that lifted an object. Where none
did, it executes the heuristic's own grasp. What it cannot clear, no planner choosing among those grasps can.

``dagger`` turns it into a teacher (Ross et al. 2011, DAgger): a learned planner's grasp is executed, and
``search`` probes the scene the learner reached for the grasp it would have taken; `dataset --probe-labels`
then trains on those labels at the learner's own states, the states a teacher's rounds never visit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import (
    SAMPLING_PLANNERS,
    GraspPlan,
    Planner,
    PlannerContext,
    Probe,
    check_depth,
    make_planner,
    normalise,
    register,
)
from hybridgrasp.policies.checkpoint import read_config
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

    def check(self, depth: np.ndarray, segmentation: np.ndarray | None) -> None:
        depth = check_depth(depth, self.camera)
        if segmentation is None or segmentation.shape != depth.shape:
            raise ValueError(f"the {self.name} planner needs the segmentation mask of the depth image")
        if self.probe is None:
            raise ValueError(f"the {self.name} planner tries grasps in the simulator: run it in collect or evaluate "
                             "(or bind an environment's probe first)")

    def until_lift(self, grasps: list[Grasp]) -> list[Tried]:
        """Probe ``grasps`` in order up to the first that lifts an object; each probe and its outcome."""
        tried = []
        for grasp in grasps:
            tried.append(Tried(grasp, self.probe(grasp).success))
            if tried[-1].success:
                break
        return tried

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        self.check(depth, segmentation)
        candidates = self.candidates(depth, segmentation)
        tried = self.until_lift(candidates)
        chosen = tried[-1].grasp if tried[-1].success else candidates[0]
        score = np.zeros(depth.shape, dtype=np.float32)
        score[chosen.v, chosen.u] = 1.0
        return GraspPlan(chosen, normalise(score), tried=tuple(tried))


@register("search")
def _search(context: PlannerContext) -> SearchPlanner:
    return SearchPlanner(context)


LEARNERS = {"hybrid-actor": None, "ggcnn": "ggcnn", "hybrid-actor-critic": "hac"}
"""A checkpoint's architecture and the planner that runs it (None: the run's own ``algo``, hpg or vpg)."""


def learner_name(run: Path) -> str:
    """The planner that runs the checkpoint ``run`` (read from its config.json)."""
    config = read_config(run)
    architecture = config.get("architecture")
    if architecture not in LEARNERS:
        raise UserError(f"checkpoint {run} is of architecture {architecture!r}; dagger's learner must be one of "
                        f"{', '.join(LEARNERS)}")
    return LEARNERS[architecture] or config.get("algo", "hpg")


class DaggerPlanner(SearchPlanner):
    """Executes a learned planner's grasp (``--checkpoint``) and records, as its ``tried``, ``search``'s probes of
    the same scene up to the first that lifts an object: the teacher's label at the learner's state (`dataset
    --probe-labels`). The learner's own grasp is not probed: its execution is the outcome (a probe and the
    execution after it disagree on about 1 % of ``search``'s grasps)."""

    name = "dagger"

    def __init__(self, context: PlannerContext) -> None:
        super().__init__(context)
        if context.checkpoint is None:
            raise UserError("the dagger planner executes a learned planner's grasps: pass its run directory as "
                            "--checkpoint")
        learner = learner_name(Path(context.checkpoint))
        if context.sample and learner not in SAMPLING_PLANNERS:
            raise UserError(f"sample changes nothing for dagger's {learner} learner")
        self.learner = make_planner(learner, context)

    def configure(self, settings) -> None:
        self.learner.configure(settings)

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        self.check(depth, segmentation)
        own = self.learner.plan(depth, rng, segmentation=segmentation)
        tried = self.until_lift(self.candidates(depth, segmentation))
        return dataclasses.replace(own, tried=tuple(tried))


@register("dagger")
def _dagger(context: PlannerContext) -> DaggerPlanner:
    return DaggerPlanner(context)
