"""H-PG's pixel with the heuristic's jaw line: is H-PG's weak part in clutter its angle? (docs/results.md, ablations)

A planner built on the public planner API, registered here (not in the package) as ``hpg-ridge``, then the
hybridgrasp CLI run with it:

    python experiments/ridge-angle/ridge.py evaluate --policy hpg-ridge=RUN --sim.scene.layout pile ...

``hpg-ridge`` grasps at an H-PG checkpoint's greedy pixel; where the heuristic finds a ridge at that pixel (its
score > 0) with its best rotation's angle, elsewhere with H-PG's own. Both maps are passed on, the angle map
merged the same way, so that ``--avoid-retries`` chooses again from them.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

import hybridgrasp as hg
from hybridgrasp.policies.heuristic import HeuristicPlanner
from hybridgrasp.policies.hpg import HybridPlanner


class RidgeAnglePlanner(HybridPlanner):
    def __init__(self, context: hg.PlannerContext) -> None:
        super().__init__(dataclasses.replace(context, sample=False), "hpg-ridge")  # greedy: no sampled angle
        self.ridges = HeuristicPlanner(context)

    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H-PG's position map, and the heuristic's angle where it has a ridge, H-PG's elsewhere."""
        probability, angles = super().maps(depth)
        score, ridge_angles = self.ridges.maps(depth)
        return probability, np.where(score > 0, ridge_angles, angles).astype(np.float32)


@hg.register("hpg-ridge")
def hpg_ridge(context: hg.PlannerContext) -> RidgeAnglePlanner:
    return RidgeAnglePlanner(context)


if __name__ == "__main__":
    from hybridgrasp.cli import main

    sys.exit(main(sys.argv[1:]))
