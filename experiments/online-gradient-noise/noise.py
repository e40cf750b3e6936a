"""``hybridgrasp train noise``: how much of H-PG's online gradient is signal, measured on a run's own rounds.

After the switch each online iteration takes one step on the gradient of Eq. 5 over its batch. A batch's
gradient g_i is the true gradient mu (what the step should follow) plus noise of covariance Sigma. Over the n
online batches a run logged, with the heads' weights held at the switch (the kept first phase):

- tr(Sigma), from the spread of the g_i about their mean;
- ||mu||^2, without bias: ||mean g||^2 - tr(Sigma) / n;
- the batches needed before their summed gradient points along mu more than along the noise (signal equal to
  noise): tr(Sigma) / ||mu||^2. Where it is far above the run's online iterations, no step size, number of
  steps or optimizer can make the online phase follow mu: there is not enough signal in its rounds;
- the cosine between the mean gradients of the even and the odd batches: two halves of the data agreeing on a
  direction (near 0: each half's mean is mostly its own noise).

For three advantages on the same grasps (the run's return less Eq. 7's batch mean, less the mean per attempt
number, and the grasp's own reward less that mean), and with --critic a fourth (each grasp's one-step TD error
under a `train hac` critic, ``CriticCredit``), each head apart. The rounds were collected by the online
policy as it moved, which the recipe's small steps keep close to the first phase (docs/results.md measures how
close).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated, require_choice, require_int, require_positive

VARIANTS = {"batch": ("reward-to-go less the batch mean (Eq. 7)", None, "batch"),
            "step": ("reward-to-go less the mean per attempt number", None, "step"),
            "immediate": ("the grasp's own reward less the mean per attempt number", 0.0, "step")}
"""The advantages compared: (name, gamma, baseline); gamma None: the run's own (the paper's 1)."""
CRITIC = ("critic", ("the grasp's TD error under --critic, less the batch mean", None, "batch"))
"""The fourth, with --critic."""
HEADS = ("position_head", "angle_head")
RANDOM = "random"
"""--step-advantage's control: a seeded random direction instead of a mean gradient."""


@dataclass(frozen=True)
class NoiseConfig(Validated):
    """Signal and noise of H-PG's online gradient over a `train hpg` run's own online rounds."""

    run: Positional[Path]
    """A `train hpg` run directory that went past its switch (it keeps first-phase/ and its rollout logs)."""
    limit: int | None = None
    """Use at most this many online iterations (the first ones)."""
    step_out: Path | None = None
    """Also write, under this directory, the first phase with its position head moved along the mean gradient of
    all the online batches (one step on all of the run's online rounds at once: what the online phase would do
    if its gradient carried no noise), one checkpoint per --step-advantage and --step-kl (ADVANTAGE-klKL/), to
    evaluate like any other. Only the position head moves: the angle head's mean gradient is mostly its last
    bias (a turn of every jaw angle at once)."""
    step_advantage: tuple[str, ...] = ("immediate", "step")
    """The advantages whose mean gradient --step-out follows: batch, step, immediate; or random, the control: a
    direction drawn at random (seeded), taken as far, to tell what a step of that size does on its own."""
    step_kl: tuple[float, ...] = (0.01, 0.1)
    """How far each step goes: the mean KL divergence (nats) of the position map after it from the map before,
    over up to 512 of the online states."""
    critic: Path | None = None
    """A `train hac` run: also measure (and --step-advantage critic follows) the TD errors under its critic."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if self.limit is not None:
            require_int("limit", self.limit, 2)
        for advantage in self.step_advantage:
            require_choice("step_advantage", advantage, (*self.variants(), RANDOM))
        for kl in self.step_kl:
            require_positive("step_kl", kl)

    def variants(self) -> dict:
        """The advantages measured: VARIANTS, and with --critic the critic's."""
        return dict(VARIANTS) | (dict([CRITIC]) if self.critic is not None else {})


def signal_and_noise(gradients: np.ndarray) -> dict:
    """The figures of the module's docstring from n per-batch gradients (n, d)."""
    g = np.asarray(gradients, dtype=np.float64)
    n = len(g)
    mean = g.mean(0)
    noise = float(((g - mean) ** 2).sum() / (n - 1))
    signal = float(mean @ mean) - noise / n
    even, odd = g[0::2].mean(0), g[1::2].mean(0)
    norms = np.linalg.norm(even) * np.linalg.norm(odd)
    return {"batches": n, "noise_trace": noise, "signal_squared": signal,
            "batches_for_signal": noise / signal if signal > 0 else None,
            "halves_cosine": float(even @ odd / norms) if norms > 0 else None}


def next_in_episode(episode: np.ndarray) -> np.ndarray:
    """Each row's next attempt in its episode (rows of an episode are in time order), -1 at an episode's end."""
    out = np.full(len(episode), -1, dtype=np.int64)
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        out[idx[:-1]] = idx[1:]
    return out


def td_advantages(reward: np.ndarray, episode: np.ndarray, value: np.ndarray, gamma: float) -> np.ndarray:
    """Each grasp's one-step TD error r_t + gamma V(s_t+1) - V(s_t) (V(s_t+1) = 0 at a round's end, as the
    critic's own target), centred on the batch mean as Eq. 7 centres returns."""
    from hybridgrasp.train.objective import centred

    value = np.asarray(value, dtype=np.float64)
    nxt = next_in_episode(episode)
    after = np.where(nxt >= 0, value[np.maximum(nxt, 0)], 0.0)
    return centred(np.asarray(reward, dtype=np.float64) + gamma * after - value)


class CriticCredit:
    """--critic: each online grasp's credit from a `train hac` run's critic (the network it acts with),
    V(s) = max_p Q(s, p, x_p(s)) over the feature grid (the value its own target bootstraps from), and
    gamma = 1 - 1 / Q_max, the critic's own discount (0 for a critic of single grasps). The TD error uses the
    grasp's own reward and the scene its attempt left, so a failure that scattered the pile is charged for what
    it left. V(s_t) is a baseline (it does not depend on the action); the bootstrapped V(s_t+1) is the
    critic's greedy value, not the sampling policy's: a bias traded for the reward-to-go's noise. (`train hpg
    --baseline critic` stepped on it, measured and removed: docs/results.md.)"""

    CHUNK = 64

    def __init__(self, run: Path) -> None:
        from hybridgrasp.policies.hac import load_critic

        self.model, meta = load_critic(Path(run))
        self.model.eval()
        self.gamma = 1.0 - 1.0 / float(meta.get("q_max", 1.0))

    def values(self, depth: np.ndarray) -> np.ndarray:
        """V(s) of each (N, H, W) depth image."""
        import torch

        from hybridgrasp.policies.nets import preprocess

        with torch.inference_mode():
            out = [self.model.grid(self.model.features(preprocess(depth[i:i + self.CHUNK])))[0].amax(-1)
                   for i in range(0, len(depth), self.CHUNK)]
        return torch.cat(out).double().numpy()

    def advantages(self, batch) -> np.ndarray:
        return td_advantages(batch.reward, batch.episode, self.values(batch.depth), self.gamma)


def first_phase(run: Path, config: dict) -> Path:
    """The run's kept checkpoint at the switch: its own, or for a branch its source's."""
    from hybridgrasp.errors import UserError
    from hybridgrasp.policies.checkpoint import WEIGHTS
    from hybridgrasp.train.schedule import FIRST_PHASE

    for source in (run, config.get("branch_from")):
        if source is not None and (Path(source) / FIRST_PHASE / WEIGHTS).is_file():
            return Path(source) / FIRST_PHASE
    raise UserError(f"{run} has no {FIRST_PHASE}/ checkpoint (nor a run it branched from): it is not a `train hpg` "
                    "run past its switch")


def online_batches(run: Path, limit: int | None):
    """The run's config, its first phase, its switch and its online training batches (its own rounds after the
    switch), iteration by iteration."""
    from hybridgrasp.errors import UserError
    from hybridgrasp.train.run import STATE, TRAIN_CONFIG
    from hybridgrasp.train.trust import logged_batches

    if not (run / TRAIN_CONFIG).is_file():
        raise UserError(f"{run} is not a `train hpg` run directory (no {TRAIN_CONFIG})")
    config = json.loads((run / TRAIN_CONFIG).read_text())
    source = first_phase(run, config)
    switch = int(json.loads((source / STATE).read_text())["iteration"])
    batches = logged_batches(run, "hpg", switch)[:limit]  # the first phase's segments are not decoded
    if len(batches) < 2:
        raise UserError(f"{run} logged {len(batches)} online iteration(s) after its switch at {switch}; "
                        "the noise needs at least 2")
    return config, source, switch, batches


def measure(cfg: NoiseConfig) -> dict:
    from hybridgrasp.policies.hpg import load_actor
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera
    from hybridgrasp.train.hpg import freeze_encoder
    from hybridgrasp.train.objective import AngleTerm, JawFootprint, advantages
    from hybridgrasp.train.run import read_metrics
    from hybridgrasp.train.schedule import FROZEN
    from hybridgrasp.train.trust import batch_gradients, kl_states

    critic = None if cfg.critic is None else CriticCredit(cfg.critic)  # before the logs: a bad path fails at once
    config, source, switch, batches = online_batches(cfg.run, cfg.limit)
    model, _ = load_actor(source)
    freeze_encoder(model)
    footprint = None
    if config.get("angle_target") == "footprint":
        sim = sim_config_from_dict(config["sim"])
        footprint = JawFootprint(make_camera(sim), sim.gripper)
    angle = AngleTerm(config.get("angle_step", "score"), footprint)
    recorded = {r["iteration"]: r["sigma"] for r in read_metrics(cfg.run, key="iteration")}
    variants = {v: (name, config.get("gamma", 1.0) if gamma is None else gamma, baseline)  # the run's gamma resolved
                for v, (name, gamma, baseline) in VARIANTS.items()}
    if critic is not None:  # its own discount, centred on the batch mean
        variants[CRITIC[0]] = (CRITIC[1][0], critic.gamma, "batch")
    grads = {(v, head): [] for v in variants for head in HEADS}
    for it, batch in batches:
        sigma = float(recorded.get(it, config.get("sigma_end", 0.1)))  # the angle's sigma the update used
        adv = {v: critic.advantages(batch) if v == "critic" else advantages(batch, FROZEN, gamma, baseline)
               for v, (_, gamma, baseline) in variants.items()}
        for key, gradient in batch_gradients(model, batch, adv, sigma, angle, HEADS).items():
            grads[key].append(gradient)
    rows = [{"key": v, "advantage": name, "gamma": gamma, "baseline": baseline,
             **{head: signal_and_noise(np.stack(grads[v, head])) for head in HEADS}}
            for v, (name, gamma, baseline) in variants.items()]
    result = {"run": str(cfg.run), "switch": switch, "iterations": [it for it, _ in batches],
              "attempts": int(sum(len(b.reward) for _, b in batches)), "variants": rows}
    if cfg.step_out is not None:
        states = kl_states([b.depth for _, b in batches])
        gradient = {v: np.mean(grads[v, "position_head"], axis=0) for v in variants}
        gradient[RANDOM] = np.random.default_rng(0).standard_normal(gradient["step"].shape)
        result["steps"] = [write_step(cfg.step_out / f"{advantage}-kl{kl:g}", source, model, states,
                                      gradient[advantage], kl, {"advantage": advantage, "kl": kl})
                           for advantage in cfg.step_advantage for kl in cfg.step_kl]
    return result


def write_step(out: Path, source: Path, model, states: np.ndarray, gradient: np.ndarray, kl: float,
               record: dict) -> dict:
    """The first phase with its position head moved down ``gradient`` (its mean loss gradient) until the
    position map is ``kl`` nats from the first phase's on average over ``states`` (``trust.kl_step``), written
    as a checkpoint with the first phase's records beside it (so that `evaluate` checks its seeds and objects
    as the run's); the model is left as it was."""
    import shutil

    from hybridgrasp.policies.checkpoint import read_config, save_weights
    from hybridgrasp.train.run import SEEN_OBJECTS, TRAIN_CONFIG
    from hybridgrasp.train.trust import head_kept, kl_step

    out.mkdir(parents=True, exist_ok=True)
    for name in (TRAIN_CONFIG, SEEN_OBJECTS):
        if (source / name).is_file():
            shutil.copy2(source / name, out / name)
    with head_kept(model):
        stats = kl_step(model, states, gradient, kl)
        save_weights(out, model.state_dict(), {**read_config(source), "noise_step": {"from": str(source), **record}})
    return {"out": str(out), **record, **stats}


def run(cfg: NoiseConfig) -> tuple[dict, str]:
    result = measure(cfg)
    n = len(result["iterations"])
    lines = [f"train noise: {cfg.run}, the heads at the switch (iteration {result['switch']}), on its {n} online "
             f"batches ({result['attempts']} attempts)",
             f"  {'advantage':75s} {'head':8s} {'batches for signal = noise':>27s} {'halves cosine':>14s}"]
    for row in result["variants"]:
        name = f"{row['key']}: {row['advantage']} (gamma {row['gamma']:g})"
        for head in HEADS:
            s = row[head]
            need = f"none detected in {n}" if s["batches_for_signal"] is None else f"{s['batches_for_signal']:.0f}"
            cos = "-" if s["halves_cosine"] is None else f"{s['halves_cosine']:+.3f}"
            lines.append(f"  {name:75s} {head.split('_')[0]:8s} {need:>27s} {cos:>14s}")
    for step in result.get("steps", []):
        lines.append(f"  {step['out']}: down the mean gradient of '{step['advantage']}' to KL {step['reached_kl']:.3g} "
                     f"(the position head moved {step['moved']:.2%}): the greedy pixel changed in "
                     f"{step['argmax_changed']:.1%} of {step['states']} online states, the map's entropy "
                     f"{step['entropy_before']:.3f} -> {step['entropy_after']:.3f} nats")
    return result, "\n".join(lines)


if __name__ == "__main__":
    import sys

    from hybridgrasp.cli import script

    sys.exit(script(NoiseConfig, run))
