"""One grasp step and one episode: the type rollouts produce, the log stores and readers give back."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path

import numpy as np

from hybridgrasp.sim.grasp import Grasp, Tried

WORLD_KEYS = ("x", "y", "z", "yaw")


@dataclass(frozen=True)
class Step:
    """One grasp attempt: what the planner saw and chose, and what happened."""

    step: int
    grasp: Grasp
    source: str
    """Who chose the grasp: "policy", or "exploration" (the heuristic during epsilon-greedy training)."""
    reward: float
    success: bool
    failure: str | None
    object_name: str | None
    """The object lifted or touched."""
    objects: tuple[str, ...]
    """Objects in the bin when the grasp was planned."""
    world: tuple[float, float, float, float]
    """Tool centre point x, y, z and yaw in the world frame."""
    sim_time: float
    """Episode clock after the grasp, seconds."""
    depth: np.ndarray | None = None
    position_probability: np.ndarray | None = None
    angle: np.ndarray | None = None
    """The planner's jaw angle at each pixel, radians."""
    log_time: int = 0
    """Nanoseconds on the log's clock (0 before it is written)."""
    tried: tuple[Tried, ...] = ()
    """The grasps a look-ahead planner probed on this image before the grasp, in order (``search``, or ``dagger``:
    ``search``'s probes of the scene its learner then grasped in)."""


@dataclass(frozen=True)
class Episode:
    """A whole episode: its index and scene seed, the objects dropped, its steps, and where it came from."""

    episode: int
    seed: int
    objects: tuple[str, ...]
    steps: tuple[Step, ...]
    planner: str = ""
    object_set: str = ""
    checkpoint: str | None = None
    iteration: int | None = None
    """The training iteration that collected it (None outside training)."""
    env: dict = field(default_factory=dict)
    """The resolved simulator config (SimConfig as JSON)."""
    path: Path | str | None = None
    """The log it was read from, a path or a URL (None for a fresh rollout)."""
    cleared: tuple[str, ...] = ()
    """A clutter round's objects taken by successful grasps."""
    lost: tuple[str, ...] = ()
    """A clutter round's objects that left the bin (taken out, not cleared)."""
    left_out: tuple[str, ...] = ()
    """Packed objects that found no room in the bin."""
    outside: tuple[str, ...] = ()
    """A clutter round's objects that came to rest in the bin but outside the grasp area (left in play)."""

    @property
    def layout(self) -> str:
        """The scene's layout as logged: single (the paper's), pile or packed (a clutter round)."""
        return self.env.get("scene", {}).get("layout", "single")

    @property
    def placed(self) -> int:
        """Objects that started the round in the bin."""
        return len(self.objects) - len(self.left_out)

    @property
    def successes(self) -> int:
        return sum(s.success for s in self.steps)

    def outcomes(self) -> list[tuple[str, bool]]:
        """(object, success) of each grasp: the object its jaws took or touched; a single-object episode's one
        object when they touched nothing, ``(none)`` in a clutter round."""
        missed = self.objects[0] if self.layout == "single" else "(none)"
        return [(s.object_name or missed, s.success) for s in self.steps]


def probe_labelled(episode: Episode) -> Episode:
    """The episode with each failed step that a look-ahead planner probed relabelled by its probes: the first
    probe other than the failed grasp itself that lifted an object becomes the step's grasp, a success with
    reward 1 and source "probe" (the object it would have lifted is not recorded). Successful steps and steps
    no other probe lifted from are kept. For ``dagger``'s rounds (the learner acted, ``search`` probed) these are the
    teacher's labels at the learner's states; ``search``'s own rounds are left as they are (it executes its
    first lifting probe, and a probe that lifted before its execution failed is not taken)."""
    steps = []
    for step in episode.steps:
        lift = None if step.success else next((t.grasp for t in step.tried if t.success and t.grasp != step.grasp),
                                              None)
        if lift is not None:
            step = replace(step, grasp=lift, source="probe", reward=1.0, success=True, failure=None,
                           object_name=None, position_probability=None, angle=None)
        steps.append(step)
    return replace(episode, steps=tuple(steps))


def reward_to_go(rewards: np.ndarray | list[float], gamma: float = 1.0) -> np.ndarray:
    """The paper's return (Eq. 6): R_t = sum_{t' >= t} r_t' within one episode (a round's remaining steps);
    with ``gamma`` < 1 the discounted variant, sum_{t' >= t} gamma^(t' - t) r_t'."""
    r = np.asarray(rewards, dtype=np.float64)
    if gamma == 1.0:
        return np.cumsum(r[::-1])[::-1].copy()
    out, running = np.zeros_like(r), 0.0
    for t in range(len(r) - 1, -1, -1):
        running = r[t] + gamma * running
        out[t] = running
    return out


def summarize(outcomes: Iterable[tuple[str, bool]]) -> dict:
    """Success rate overall and per object from (object, success) pairs."""
    per: dict[str, list[bool]] = defaultdict(list)
    outcomes = list(outcomes)
    for name, ok in outcomes:
        per[name].append(ok)
    return {
        "trials": len(outcomes),
        "success_rate": sum(ok for _, ok in outcomes) / len(outcomes) if outcomes else float("nan"),
        "per_object": {n: {"trials": len(v), "success_rate": sum(v) / len(v)} for n, v in sorted(per.items())},
    }


RETRY_DISTANCE = 0.01
"""Metres between tool centres (x, y) within which a grasp after a failed one counts as its retry."""
RETRY_ANGLE = 0.2
"""Radians between jaw lines within which it does."""


def is_retry(step: Step, before: Step) -> bool:
    """Whether ``step`` tries again, at the same place and jaw line, the failed grasp ``before`` (the step
    just before it in its round)."""
    x, y, _, yaw = step.world
    bx, by, _, byaw = before.world
    turn = abs((yaw - byaw + np.pi / 2) % np.pi - np.pi / 2)  # jaw lines: yaw and yaw + pi are the same
    return not before.success and np.hypot(x - bx, y - by) < RETRY_DISTANCE and turn < RETRY_ANGLE


BY_ATTEMPT = 5
"""``clutter_metrics``' ``by_attempt`` counts the first attempts of a round one by one, the rest together."""


def clutter_metrics(episodes: Iterable[Episode]) -> dict | None:
    """Grasp success rate GSR (successful grasps / attempts), declutter rate DR (objects removed by successful
    grasps / objects placed) and attempts per cleared object over the pile and packed rounds among
    ``episodes``; the attempts after a failed and after a successful grasp and their successes; retries
    (``is_retry``: a failed grasp tried again in the same place, which a planner that sees only the depth image
    makes whenever the failure left the scene as it was) and their successes; ``by_attempt``, [successes,
    attempts] of a round's 1st, 2nd, ... attempt (the last entry: the ``BY_ATTEMPT``-th and later; only the
    1st sees the same scenes whatever the planner, the later ones those its own grasps left); None when there
    are no rounds."""
    rounds = [e for e in episodes if e.layout != "single"]
    if not rounds:
        return None
    attempts = sum(len(e.steps) for e in rounds)
    successes = sum(e.successes for e in rounds)
    cleared, placed = sum(len(e.cleared) for e in rounds), sum(e.placed for e in rounds)
    retries = [s for e in rounds for before, s in pairwise(e.steps) if is_retry(s, before)]
    after = {ok: [s.success for e in rounds for before, s in pairwise(e.steps) if before.success == ok]
             for ok in (False, True)}
    by_attempt = [[0, 0] for _ in range(BY_ATTEMPT)]
    for e in rounds:
        for t, s in enumerate(e.steps):
            place = by_attempt[min(t, BY_ATTEMPT - 1)]
            place[0] += s.success
            place[1] += 1
    return {"rounds": len(rounds), "attempts": attempts, "gsr": successes / attempts if attempts else float("nan"),
            "dr": cleared / placed if placed else float("nan"), "cleared": cleared, "placed": placed,
            "lost": sum(len(e.lost) for e in rounds), "outside": sum(len(e.outside) for e in rounds),
            "attempts_per_cleared": attempts / cleared if cleared else float("nan"),
            "after_failure": len(after[False]), "after_failure_successes": sum(after[False]),
            "after_success": len(after[True]), "after_success_successes": sum(after[True]),
            "retries": len(retries), "retry_successes": sum(s.success for s in retries), "by_attempt": by_attempt}


def retry_text(c: dict) -> str:
    """'R retries of a failed grasp (S succeeded) of A attempts after a failure', for summaries."""
    return f"{c['retries']} retries of a failed grasp ({c['retry_successes']} succeeded) of {c['after_failure']} " \
           "attempts after a failure"


def clutter_per_object(episodes: Iterable[Episode]) -> dict[str, dict]:
    """Per object over the clutter rounds: placed, cleared and DR; the attempts whose jaws touched it (the
    simulator names the object a grasp took or touched), their successes and GSR. A grasp that touched nothing
    belongs to no object: it is counted under ``(none)``."""
    rows: dict[str, dict] = defaultdict(lambda: {"placed": 0, "cleared": 0, "attempts": 0, "successes": 0})
    for e in episodes:
        if e.layout == "single":
            continue
        left = list(e.left_out)
        for name in e.objects:
            if name in left:
                left.remove(name)
            else:
                rows[name]["placed"] += 1
        for name in e.cleared:
            rows[name]["cleared"] += 1
        for s in e.steps:
            row = rows[s.object_name or "(none)"]
            row["attempts"] += 1
            row["successes"] += s.success
    for row in rows.values():
        row["dr"] = row["cleared"] / row["placed"] if row["placed"] else None
        row["gsr"] = row["successes"] / row["attempts"] if row["attempts"] else None
    return dict(sorted(rows.items()))


def per_object_lines(per_object: dict) -> list[str]:
    """The per-object rows of a summary, as collect and logs info print them."""
    return [f"  {name:<14} {row['success_rate']:6.1%}  ({row['trials']} trials)" for name, row in per_object.items()]
