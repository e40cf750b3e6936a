"""H-PG's and Vanilla-PG's schedules (the paper's section 3): the phases and H-PG's switch, heuristic
epsilon-greedy exploration decaying over the first 30 % of iterations, the angle's sigma with it, each phase's
discount, a logged first phase's length; and which settings a resumed or branched run may give anew."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from hybridgrasp.config import RUN_OPTIONS
from hybridgrasp.errors import UserError
from hybridgrasp.train.recipes import PGConfig, TrainHPGConfig
from hybridgrasp.train.run import STATE

PRETRAIN, FROZEN = "reward-to-go", "frozen-centred"
FIRST_PHASE = "first-phase"
RESUME_MAY_CHANGE = ("out", "branch_from", "workers", "backend", "ray_address", "recipe", "first_phase_passes",
                     *RUN_OPTIONS)
"""Settings a resumed (or branched) run may give anew: none of them changes what the run computes (the schedule
--first-phase-passes sizes is compared as --iterations, --switch-fraction and --explore-fraction)."""
BRANCH_MAY_CHANGE = (*RESUME_MAY_CHANGE, "frozen_lr", "frozen_gamma", "baseline", "trust_kl")
"""A branch may also set --frozen-lr, --frozen-gamma, --baseline and --trust-kl: they act only after the switch,
which the first phase never saw."""


FIRST_PHASE_MAY_CHANGE = ("iterations", "switch_fraction", "explore_fraction")
"""And while a logged first phase (--pretrain-batches) has not been left, in the run as started and as resumed:
a logged batch depends on its iteration alone, so a run whose switch moves from N to M is the run with its switch
at M, provided every iteration already run keeps its exploration schedule (resume checks it and says which
--explore-fraction keeps it)."""


def resume_may_change(cfg: PGConfig):
    """What a resume of ``cfg`` may set anew, from the saved run's settings and its checkpoint's iteration."""

    def may_change(saved: dict, step: int) -> tuple[str, ...]:
        if not isinstance(cfg, TrainHPGConfig) or cfg.pretrain_batches is None:
            return RESUME_MAY_CHANGE
        before = dataclasses.replace(cfg, **{k: saved.get(k, getattr(cfg, k)) for k in FIRST_PHASE_MAY_CHANGE})
        if before == cfg or not step <= switch_iteration(before) or not step <= switch_iteration(cfg):
            return RESUME_MAY_CHANGE

        def schedule(c: PGConfig) -> list[tuple[float, float]]:
            return [(sigma(c, i), epsilon(c, i)) for i in range(step)]

        if not np.allclose(schedule(before), schedule(cfg), rtol=1e-12, atol=0):
            keep = before.explore_fraction * before.iterations / cfg.iterations
            raise UserError(f"cannot resume {cfg.out} with its first phase lengthened: the {step} iterations it ran "
                            f"explored over {before.explore_fraction * before.iterations:g} iterations, which "
                            f"--iterations {cfg.iterations} with --explore-fraction {cfg.explore_fraction!r} changes "
                            f"(--explore-fraction {keep!r} keeps it)")
        return (*RESUME_MAY_CHANGE, *FIRST_PHASE_MAY_CHANGE)

    return may_change


def branch_may_change(cfg: PGConfig) -> tuple[str, ...]:
    """What a branch of ``cfg`` may set anew: BRANCH_MAY_CHANGE, and --batch where a logged first phase of its
    own --pretrain-batch rows (itself checked) leaves --batch acting only on the online iterations."""
    pinned = getattr(cfg, "pretrain_batches", None) is not None and getattr(cfg, "pretrain_batch", None) is not None
    return (*BRANCH_MAY_CHANGE, "batch") if pinned else BRANCH_MAY_CHANGE


# 1. Schedules ----------------------------------------------------------------------------------------------

def switch_iteration(cfg: PGConfig) -> int | None:
    """First iteration of H-PG's second phase (frozen encoder, Eq. 7); None for Vanilla-PG, which has none."""
    return round(cfg.switch_fraction * cfg.iterations) if isinstance(cfg, TrainHPGConfig) else None


def sized_first_phase(cfg: PGConfig, rows: int) -> PGConfig:
    """``cfg`` with its logged first phase lengthened to --first-phase-passes over ``rows`` rows (the nearest
    multiple of --eval-every), where its switch comes sooner: as many online iterations after it, and the
    exploration's decay over as many iterations."""
    passes = getattr(cfg, "first_phase_passes", None)
    if passes is None or cfg.pretrain_batches is None:
        return cfg
    every, switch = cfg.eval_every, switch_iteration(cfg)
    first = every * round(passes * rows / (cfg.pretrain_batch or cfg.batch) / every)
    if first <= switch:
        return cfg
    iterations = first + cfg.iterations - switch
    return dataclasses.replace(cfg, iterations=iterations, switch_fraction=first / iterations,
                               explore_fraction=cfg.explore_fraction * cfg.iterations / iterations)


def branched_schedule(cfg: PGConfig) -> PGConfig:
    """A branch (--branch-from) of a lengthened first phase (by --first-phase-passes, or on resume), given the
    schedule it was lengthened from (fewer --iterations, exploring over as many), goes on with the lengthened one:
    Vanilla-PG from a sized first phase gets as many online iterations as the H-PG run it branches from. (With
    fewer --iterations the branch would be refused.)"""
    kept = None if cfg.branch_from is None else Path(cfg.branch_from) / FIRST_PHASE / STATE
    if kept is None or not kept.is_file():
        return cfg  # start() names a missing first phase
    saved = json.loads(kept.read_text()).get("config", {})
    if not cfg.iterations < saved.get("iterations", 0) or "explore_fraction" not in saved:
        return cfg
    span = saved["explore_fraction"] * saved["iterations"]
    if not np.isclose(cfg.explore_fraction * cfg.iterations, span, rtol=1e-12, atol=0):
        return cfg
    lengthened = {k: saved[k] for k in FIRST_PHASE_MAY_CHANGE if hasattr(cfg, k)}
    return dataclasses.replace(cfg, **lengthened)


def discount(cfg: PGConfig, phase: str) -> float:
    """The return's discount in ``phase``: --frozen-gamma after H-PG's switch where given, else --gamma."""
    frozen = getattr(cfg, "frozen_gamma", None)
    return frozen if phase == FROZEN and frozen is not None else cfg.gamma


def phase_of(cfg: PGConfig, iteration: int) -> str:
    switch = switch_iteration(cfg)
    return FROZEN if switch is not None and iteration >= switch else PRETRAIN


def epsilon(cfg: PGConfig, iteration: int) -> float:
    """1 decaying linearly to epsilon_end over the first explore_fraction of iterations, then constant."""
    span = cfg.explore_fraction * cfg.iterations
    if span <= 0:
        return cfg.epsilon_end
    return max(cfg.epsilon_end, 1.0 - (1.0 - cfg.epsilon_end) * iteration / span)


def sigma(cfg: PGConfig, iteration: int) -> float:
    """Angle standard deviation, scheduled alongside epsilon."""
    span = cfg.explore_fraction * cfg.iterations
    frac = min(1.0, iteration / span) if span > 0 else 1.0
    return cfg.sigma_start + (cfg.sigma_end - cfg.sigma_start) * frac
