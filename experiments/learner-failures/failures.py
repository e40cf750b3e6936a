"""Where do the learner's greedy grasps fail: at the pixel it chose, or at the jaw angle it chose there?

The learner (the shipped weights, or a run directory) plays development rounds of random-test piles of 5 as
`evaluate` plays them; before each of its grasps is executed, the simulator's look-ahead (`GraspEnv.probe`, the
bin put back after each probe) tries it. Where the probe fails, the same pixel is probed at 16 jaw angles
(11.25 degrees apart), then the learner's next 5 pixels of its angle map (each at least 4 pixels from the
better ones) at their own angles. Each failure is then one of: *the angle* (another angle at its pixel lifts an
object), *the pixel ranking* (no angle there does, one of its next pixels does), *neither*. The learner's own
grasp is executed either way, so the rounds are its own.

    python experiments/learner-failures/failures.py --rounds 50 --out experiments/learner-failures/polyak-s0
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

import hybridgrasp as hg
from hybridgrasp.policies.equi import ANGLE_MAP_PIXELS, ANGLE_MAP_SPACING, spread_best
from hybridgrasp.seeds import DEVELOPMENT_CLUTTER

ANGLES = [-math.pi / 2 + k * math.pi / 16 for k in range(16)]
NEXT_PIXELS = 5


class Diagnosis(hg.Planner):
    """The learner's greedy plan, unchanged; what the look-ahead finds around it is kept in ``records``."""

    name = "learner-diagnosis"

    def __init__(self, context: hg.PlannerContext) -> None:
        self.learner = hg.make_planner("equi", context)
        self.probe = None
        self.records: list[dict] = []

    def bind_probe(self, probe) -> None:
        self.probe = probe

    def plan(self, depth, rng, *, segmentation=None) -> hg.GraspPlan:
        plan = self.learner.plan(depth, rng, segmentation=segmentation)
        g = plan.grasp
        record = {"probe": bool(self.probe(g).success)}
        if not record["probe"]:
            lifting = [a for a in ANGLES if self.probe(hg.Grasp(g.u, g.v, a)).success]
            record["angle_fixes"] = bool(lifting)
            record["lifting_angles"] = len(lifting)
            if lifting:  # how far the nearest lifting angle is from the learner's (the jaws repeat every pi)
                record["nearest_degrees"] = round(min(
                    math.degrees(abs((a - g.angle + math.pi / 2) % math.pi - math.pi / 2)) for a in lifting), 1)
            q = self.learner.values(depth)
            w = depth.shape[1]
            order = [int(i) for i in spread_best(q, ANGLE_MAP_PIXELS, ANGLE_MAP_SPACING)]
            others = [i for i in order if (i % w, i // w) != (g.u, g.v)][:NEXT_PIXELS]
            record["next_pixel_fixes"] = any(
                self.probe(hg.Grasp(i % w, i // w, float(plan.angle.reshape(-1)[i]))).success for i in others)
        self.records.append(record)
        return plan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=None, help="an equi run (default: the shipped weights)")
    parser.add_argument("--rounds", type=int, default=50)
    parser.add_argument("--seed", type=int, default=DEVELOPMENT_CLUTTER)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    planner: list[Diagnosis] = []

    @hg.register("learner-diagnosis")
    def _factory(context):
        planner.append(Diagnosis(context))
        return planner[-1]

    sim = hg.SimConfig(scene=hg.SceneConfig(layout="pile"))
    spec = hg.RolloutSpec("learner-diagnosis", "random-test", sim, args.seed, checkpoint=args.checkpoint,
                          keep_images=False)
    episodes = list(hg.run_episodes(spec, list(range(args.rounds))))
    records = planner[0].records
    executed = [s.success for e in episodes for s in e.steps]
    assert len(executed) == len(records), (len(executed), len(records))
    failed = [r for r, ok in zip(records, executed, strict=True) if not ok]
    probed = [r for r in failed if "angle_fixes" in r]
    summary = {
        "rounds": args.rounds, "seed": args.seed, "checkpoint": str(args.checkpoint or "shipped"),
        "grasps": len(executed), "failures": len(failed),
        "gsr": round(100 * sum(executed) / len(executed), 1),
        "probe_disagreed": sum(r["probe"] != ok for r, ok in zip(records, executed, strict=True)),
        "failures_probed": len(probed),
        "the_angle": sum(r["angle_fixes"] for r in probed),
        "the_pixel_ranking": sum(not r["angle_fixes"] and r["next_pixel_fixes"] for r in probed),
        "neither": sum(not r["angle_fixes"] and not r["next_pixel_fixes"] for r in probed),
    }
    fixed = [r for r in probed if r["angle_fixes"]]
    if fixed:
        nearest = sorted(r["nearest_degrees"] for r in fixed)
        summary |= {"lifting_angles_of_16_median": float(np.median([r["lifting_angles"] for r in fixed])),
                    "nearest_lifting_degrees_median": float(np.median(nearest)),
                    "nearest_lifting_within_15_degrees": sum(d <= 15 for d in nearest),
                    "nearest_lifting_beyond_45_degrees": sum(d > 45 for d in nearest)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (args.out / "records.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
