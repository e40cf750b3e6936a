"""``hybridgrasp train agreement``: how closely a trained hybrid actor reproduces logged successful grasps.

H-PG's first phase scores exploration (heuristic) grasps with Eq. 6, so what it learns there is, in effect,
to put the heuristic's successful grasps first. This measures that without the simulator: for each logged
success, the distance from the actor's argmax pixel to the logged pixel, and the angle between the actor's
mean M_phi at the logged pixel and the logged angle (on the circle of jaw lines: 0 to 90 degrees, chance is
a median of 45). Per object as well, since some objects' logged angles are arbitrary (round ones).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_int


@dataclass(frozen=True)
class AgreementConfig(Validated):
    """Compare a `train hpg|vpg` run's greedy pixel and mean angle with the successes of a `dataset pg` set."""

    run: Positional[Path]
    """Run directory (or any directory holding an H-PG model.safetensors + config.json)."""
    batches: Path = Path("runs/pg-data")
    """A `dataset pg` directory; best one the run did not train on."""
    limit: int = 500
    """At most this many successes (the first ones), to keep it quick."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        require_int("limit", self.limit, 1)


def _summary(pixel_px: np.ndarray, angle_deg: np.ndarray) -> dict:
    return {"n": int(pixel_px.size), "pixel_median_px": float(np.median(pixel_px)),
            "pixel_p90_px": float(np.percentile(pixel_px, 90)), "angle_median_deg": float(np.median(angle_deg)),
            "angle_over_45_fraction": float(np.mean(angle_deg > 45))}


def agreement(cfg: AgreementConfig) -> dict:
    import torch

    from hybridgrasp.datasets.pg import read_pg_rows
    from hybridgrasp.errors import UserError
    from hybridgrasp.policies.hpg import load_actor
    from hybridgrasp.policies.nets import preprocess
    from hybridgrasp.sim.grasp import wrap_angle

    model, _ = load_actor(cfg.run)
    rows = read_pg_rows(cfg.batches, ("pixel", "angle", "reward", "object"))
    chosen = np.flatnonzero(rows["reward"] > 0)[: cfg.limit]
    if chosen.size == 0:
        raise UserError(f"{cfg.batches} holds no successful grasps")
    w = rows["depth"].shape[2]
    pixel_px, angle_deg = [], []
    with torch.inference_mode():
        for start in range(0, chosen.size, 32):
            idx = chosen[start:start + 32]
            logits, mean = model(preprocess(rows["depth"][idx]))
            best = logits.argmax(1).numpy()
            target = rows["pixel"][idx].astype(np.int64)
            pixel_px.append(np.hypot(best % w - target % w, best // w - target // w))
            mu = mean.gather(1, torch.as_tensor(target)[:, None])[:, 0].numpy()
            angle_deg.append(np.degrees(np.abs(wrap_angle(rows["angle"][idx] - mu))))
    pixel_px, angle_deg = np.concatenate(pixel_px), np.concatenate(angle_deg)
    objects = rows["object"][chosen].astype(str)
    per_object = {name: _summary(pixel_px[objects == name], angle_deg[objects == name])
                  for name in sorted(set(objects))}
    return {"run": str(cfg.run), "batches": str(cfg.batches), **_summary(pixel_px, angle_deg),
            "per_object": per_object}


def run(cfg: AgreementConfig) -> tuple[dict, str]:
    result = agreement(cfg)
    lines = [f"train agreement: {cfg.run} against {result['n']} logged successes in {cfg.batches}",
             f"  {'':14s} {'n':>5s} {'pixel med':>10s} {'p90':>6s} {'angle med':>10s} {'>45deg':>7s}"]
    for name, s in [("all", result), *result["per_object"].items()]:
        lines.append(f"  {name:14s} {s['n']:5d} {s['pixel_median_px']:8.1f}px {s['pixel_p90_px']:5.1f} "
                     f"{s['angle_median_deg']:8.1f}deg {s['angle_over_45_fraction']:7.0%}")
    return result, "\n".join(lines)


if __name__ == "__main__":
    import sys

    from hybridgrasp.cli import script

    sys.exit(script(AgreementConfig, run))
