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

For the run's own advantage and for others on the same grasps (Eq. 7's batch mean, the mean per attempt
number, the immediate reward), each head apart. The rounds were collected by the online policy as it moved,
which the recipe's small steps keep close to the first phase (docs/results.md measures how close).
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
HEADS = ("position_head", "angle_head")


@dataclass(frozen=True)
class NoiseConfig(Validated):
    """Signal and noise of H-PG's online gradient over a `train hpg` run's own online rounds."""

    run: Positional[Path]
    """A `train hpg` run directory that went past its switch (it keeps first-phase/ and its rollout logs)."""
    limit: int | None = None
    """Use at most this many online iterations (the first ones)."""
    step_out: Path | None = None
    """Also write, here, the first phase with its heads moved along the mean gradient of all the online batches
    (one step on all of the run's online rounds at once: what the online phase would do if its gradient carried
    no noise), to evaluate like any checkpoint."""
    step_advantage: str = "immediate"
    """The advantage whose mean gradient --step-out follows: batch, step or immediate."""
    step_move: float = 0.01
    """How far --step-out moves each head: this fraction of its norm."""
    json: bool = False
    """Print the figures as one JSON object on stdout."""

    def validate(self) -> None:
        if self.limit is not None:
            require_int("limit", self.limit, 2)
        require_choice("step_advantage", self.step_advantage, tuple(VARIANTS))
        require_positive("step_move", self.step_move)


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


def first_phase(run: Path, config: dict) -> Path:
    """The run's kept checkpoint at the switch: its own, or for a branch its source's."""
    from hybridgrasp.errors import UserError
    from hybridgrasp.train.hpg import FIRST_PHASE

    for source in (run, config.get("branch_from")):
        if source is not None and (Path(source) / FIRST_PHASE / "model.safetensors").is_file():
            return Path(source) / FIRST_PHASE
    raise UserError(f"{run} has no {FIRST_PHASE}/ checkpoint (nor a run it branched from): it is not a `train hpg` "
                    "run past its switch")


def online_batches(run: Path, limit: int | None):
    """The run's online training batches (its own rounds after the switch), iteration by iteration."""
    from hybridgrasp.errors import UserError
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.train.hpg import Batch

    config = json.loads((run / "train_config.json").read_text())
    state = json.loads((first_phase(run, config) / "state.json").read_text())
    switch = int(state["iteration"])
    by_iteration: dict[int, list] = {}
    for episode in read_episodes(sorted(run.glob("rollouts-*.mcap"))):
        if episode.planner == "hpg" and episode.iteration is not None and episode.iteration >= switch:
            by_iteration.setdefault(episode.iteration, []).append(episode)
    iterations = sorted(by_iteration)[:limit]
    if len(iterations) < 2:
        raise UserError(f"{run} logged {len(iterations)} online iteration(s) after its switch at {switch}; "
                        "the noise needs at least 2")
    return config, switch, [(it, Batch.of(by_iteration[it])) for it in iterations]


def measure(cfg: NoiseConfig) -> dict:
    import torch

    from hybridgrasp.errors import UserError
    from hybridgrasp.policies.hpg import load_actor
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera
    from hybridgrasp.train.hpg import FROZEN, AngleTerm, JawFootprint, advantages, freeze_encoder, policy_loss

    if not (cfg.run / "train_config.json").is_file():
        raise UserError(f"{cfg.run} is not a `train hpg` run directory (no train_config.json)")
    config, switch, batches = online_batches(cfg.run, cfg.limit)
    model, _ = load_actor(first_phase(cfg.run, config))
    freeze_encoder(model)
    footprint = None
    if config.get("angle_target") == "footprint":
        sim = sim_config_from_dict(config["sim"])
        footprint = JawFootprint(make_camera(sim), sim.gripper)
    angle = AngleTerm(config.get("angle_step", "score"), footprint)
    metrics = (cfg.run / "metrics.jsonl").read_text().splitlines()
    recorded = {r["iteration"]: r["sigma"] for r in map(json.loads, metrics)}
    params = {head: [p for name, p in model.named_parameters() if name.startswith(head)] for head in HEADS}
    grads = {(v, head): [] for v in VARIANTS for head in HEADS}
    for it, batch in batches:
        sigma = float(recorded.get(it, config.get("sigma_end", 0.1)))  # the angle's sigma the update used
        for v, (_, gamma, baseline) in VARIANTS.items():
            adv = advantages(batch, FROZEN, config.get("gamma", 1.0) if gamma is None else gamma, baseline)
            model.zero_grad(set_to_none=True)
            loss, _ = policy_loss(model, batch, adv, sigma, angle)
            if loss is not None:
                loss.backward()
            for head in HEADS:
                grads[v, head].append(torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                                                 for p in params[head]]).numpy().copy())
    rows = [{"key": v, "advantage": name, "gamma": config.get("gamma", 1.0) if gamma is None else gamma,
             "baseline": baseline, **{head: signal_and_noise(np.stack(grads[v, head])) for head in HEADS}}
            for v, (name, gamma, baseline) in VARIANTS.items()]
    result = {"run": str(cfg.run), "switch": switch, "iterations": [it for it, _ in batches],
              "attempts": int(sum(len(b.reward) for _, b in batches)), "variants": rows}
    if cfg.step_out is not None:
        mean = {head: np.mean(grads[cfg.step_advantage, head], axis=0) for head in HEADS}
        depth = np.concatenate([b.depth for _, b in batches])
        before = greedy_maps(model, depth)
        result["step"] = write_step(cfg, first_phase(cfg.run, config), model, params, mean)
        after = greedy_maps(model, depth)
        result["step"].update({"states": len(depth), "argmax_changed": float(np.mean(before[0] != after[0])),
                               "entropy_before": float(before[1].mean()), "entropy_after": float(after[1].mean())})
    return result


def greedy_maps(model, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The greedy pixel and the position map's entropy (nats) of each state."""
    import torch

    from hybridgrasp.policies.nets import preprocess

    best, entropy = [], []
    with torch.inference_mode():
        for start in range(0, len(depth), 64):
            logits, _ = model(preprocess(depth[start:start + 64]))
            log_p = torch.log_softmax(logits, -1)
            best.append(logits.argmax(1).numpy())
            entropy.append(-(log_p.exp() * log_p).sum(-1).numpy())
    return np.concatenate(best), np.concatenate(entropy)


def write_step(cfg: NoiseConfig, source: Path, model, params: dict, mean: dict) -> dict:
    """The first phase with each head moved --step-move of its norm down its mean loss gradient, written as a
    checkpoint (the first phase's records beside it, so `evaluate` checks its seeds and objects as the run's)."""
    import shutil

    import torch

    from hybridgrasp.policies.checkpoint import read_config, save_weights

    moved = {}
    with torch.no_grad():
        for head in HEADS:
            weights = torch.cat([p.reshape(-1) for p in params[head]])
            direction = torch.as_tensor(mean[head], dtype=weights.dtype)
            if float(direction.norm()) == 0:
                continue
            delta = -cfg.step_move * float(weights.norm()) * direction / direction.norm()
            offset = 0
            for p in params[head]:
                p += delta[offset:offset + p.numel()].reshape(p.shape)
                offset += p.numel()
            moved[head] = float(delta.norm() / weights.norm())
    cfg.step_out.mkdir(parents=True, exist_ok=True)
    for record in ("train_config.json", "objects.json"):
        if (source / record).is_file():
            shutil.copy2(source / record, cfg.step_out / record)
    save_weights(cfg.step_out, model.state_dict(), {**read_config(source), "noise_step": {
        "from": str(source), "advantage": cfg.step_advantage, "move": cfg.step_move}})
    return {"out": str(cfg.step_out), "advantage": cfg.step_advantage, "moved": moved}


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
    if "step" in result:
        step = result["step"]
        lines.append(f"  the first phase moved along the mean gradient of '{step['advantage']}' -> {step['out']}: "
                     f"the greedy pixel changed in {step['argmax_changed']:.1%} of the {step['states']} online states, "
                     f"the position map's entropy {step['entropy_before']:.3f} -> {step['entropy_after']:.3f} nats")
    return result, "\n".join(lines)
