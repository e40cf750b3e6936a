"""H-PG's objective, both phases: a batch of grasps, its advantages (Eq. 6's reward-to-go in the first phase;
after the switch Eq. 7's, centred on the batch mean or on the mean per attempt number) and the update (Eqs.
4-5): one REINFORCE step on log pi(p|s) + w log pi(phi|s, p), the angle term read at the grasp's pixel (Eq. 4)
or over its jaw footprint (our deviation, docs/hpg.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hybridgrasp.logs.records import reward_to_go
from hybridgrasp.policies.hpg import HybridActor, hybrid_log_prob, normal_log_density, position_log_prob, wrap
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim.jaws import Footprint
from hybridgrasp.train.schedule import FROZEN


@dataclass(frozen=True)
class Batch:
    """Grasps of one iteration: what the policy saw, what was done, what came of it."""

    depth: np.ndarray
    """(N, H, W) float32 metres."""
    pixel: np.ndarray
    """(N,) row-major pixel index."""
    angle: np.ndarray
    """(N,) jaw angle phi."""
    reward: np.ndarray
    """(N,) reward of each grasp."""
    episode: np.ndarray
    """(N,) episode of each grasp, in time order within an episode."""
    returns: np.ndarray | None = None
    """(N,) each grasp's return, where the batch does not hold its whole episode (logged rows drawn at random:
    computed over the whole episode when the rows were read); None: from ``reward`` within the batch."""

    @classmethod
    def of(cls, episodes) -> Batch:
        steps = [(e.episode, s) for e in episodes for s in e.steps]
        return cls(depth=np.stack([s.depth for _, s in steps]),
                   pixel=np.array([s.grasp.index(s.depth.shape[1]) for _, s in steps]),
                   angle=np.array([s.grasp.angle for _, s in steps]), reward=np.array([s.reward for _, s in steps]),
                   episode=np.array([e for e, _ in steps]))


def centred(advantages: np.ndarray | list[float]) -> np.ndarray:
    """Eq. 7: A(tau) = r(tau) - mean over the batch of r(tau) (the paper's "standardised" advantage)."""
    a = np.asarray(advantages, dtype=np.float64)
    return a - a.mean() if a.size else a


def step_of(episode: np.ndarray) -> np.ndarray:
    """Each row's attempt number within its episode (rows of an episode are in time order)."""
    out = np.zeros(len(episode), dtype=np.int64)
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        out[idx] = np.arange(idx.size)
    return out


def centred_by_step(returns: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Each return less the batch's mean return at the same attempt number of a round: a time-dependent
    baseline (unbiased, as any baseline that does not depend on the action). With one attempt per episode it is
    Eq. 7 exactly; in clutter an early attempt's reward-to-go sums more remaining attempts than a late one's, so
    Eq. 7's single mean tells the policy mainly how early in its round a grasp was."""
    out = np.asarray(returns, dtype=np.float64).copy()
    step = step_of(episode)
    for k in np.unique(step):
        idx = step == k
        out[idx] -= out[idx].mean()
    return out


def advantages(batch: Batch, phase: str, gamma: float = 1.0, baseline: str = "batch") -> np.ndarray:
    """Eq. 6 (reward-to-go within each episode, discounted by ``gamma``); in the frozen phase, Eq. 7 (centred
    on the batch mean; ``baseline`` "step": on the mean at the same attempt number of a round)."""
    if batch.returns is not None:
        out = np.asarray(batch.returns, dtype=np.float64)
    else:
        out = np.zeros(len(batch.reward))
        for episode in np.unique(batch.episode):
            idx = np.nonzero(batch.episode == episode)[0]
            out[idx] = reward_to_go(batch.reward[idx], gamma)
    if phase != FROZEN:
        return out
    return centred_by_step(out, batch.episode) if baseline == "step" else centred(out)


def episode_returns(source: np.ndarray, episode: np.ndarray, step: np.ndarray, reward: np.ndarray,
                    gamma: float) -> np.ndarray:
    """Each logged row's return over its whole episode (rows of one episode share source and episode, ordered
    by step)."""
    out = np.zeros(len(reward))
    order = np.lexsort((step, episode, source))
    keys = np.stack([np.unique(source, return_inverse=True)[1][order], episode[order]], axis=1)
    starts = np.flatnonzero(np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)])
    for a, b in zip(starts, np.r_[starts[1:], len(order)], strict=True):
        rows = order[a:b]
        out[rows] = reward_to_go(reward[rows], gamma)
    return out


# 3. The update ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class JawFootprint:
    """The pixels an angle label covers under ``--angle-target footprint``: each grasp's jaw footprint
    (``sim.jaws.Footprint``, scaled by the depth at its pixel), ~7 x 6 px at 128 px."""

    camera: object
    gripper: object

    def weights(self, depth: np.ndarray, pixel: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """(N, H*W) float32: each grasp's footprint, normalised to sum to one."""
        n, h, w = depth.shape
        out = np.zeros((n, h * w), np.float32)
        for i, (index, phi) in enumerate(zip(pixel, angle, strict=True)):
            v, u = divmod(int(index), w)
            mask = Footprint.of_jaws(self.camera, self.gripper, float(depth[i, v, u])).mask((h, w), u, v, float(phi))
            out[i] = mask.reshape(-1) / mask.sum()
        return out


def footprint_log_prob(mean: torch.Tensor, weights: torch.Tensor, angle: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum_k w_k log N(phi; M_phi[k], sigma) over each grasp's footprint pixels k: Eq. 4's angle term read at
    every pixel the jaws cover (with weights one-hot at the pixel it is log pi(phi|s, p) exactly)."""
    return (weights * normal_log_density(wrap(angle[:, None] - mean), sigma)).sum(-1)


@dataclass(frozen=True)
class AngleTerm:
    """How the update weighs and reads Eq. 4's angle term; the default is Eq. 4 as written."""

    step: str = "score"
    """'score' (w = 1) or 'natural' (w = sigma^2: the natural gradient of the Normal mean, an angle error in
    radians; with w = 1 the angle term outweighs the position term by 1/sigma^2 in the encoder's gradient)."""
    footprint: JawFootprint | None = None
    """Read M_phi over each grasp's jaw footprint (None: at its pixel)."""

    def factor(self, sigma: float) -> float:
        return sigma ** 2 if self.step == "natural" else 1.0

    def log_probs(self, logits, mean, batch: Batch, keep: np.ndarray, sigma: float):
        """log pi(p|s) and the angle term of the kept grasps."""
        pixel = torch.as_tensor(batch.pixel[keep], dtype=torch.long)
        phi = torch.as_tensor(batch.angle[keep], dtype=torch.float32)
        if self.footprint is None:
            return hybrid_log_prob(logits, mean, pixel, phi, sigma)
        weights = torch.from_numpy(self.footprint.weights(batch.depth[keep], batch.pixel[keep], batch.angle[keep]))
        return position_log_prob(logits, pixel), footprint_log_prob(mean, weights, phi, sigma)


def policy_loss(model: HybridActor, batch: Batch, adv_all: np.ndarray, sigma: float, angle: AngleTerm = AngleTerm(),
                features: torch.Tensor | None = None):
    """Eq. 5's loss, -sum_i (log pi(p_i|s_i) + w log pi(phi_i|s_i, p_i)) A_i / N, over the grasps whose advantage
    is not zero (a zero adds nothing to the gradient: left out of the forward and backward passes, the mean
    still over the whole batch); with what ``_diagnostics`` reads. None where no grasp carries signal.
    ``features``: the batch's encoder features, computed once where the encoder is frozen."""
    keep = np.flatnonzero(adv_all != 0)
    if keep.size == 0:
        return None, None
    adv = torch.as_tensor(adv_all[keep], dtype=torch.float32)
    if features is None:
        logits, mean = model(preprocess(batch.depth[keep]))
    else:
        logits, mean = model.heads(features[torch.as_tensor(keep)], batch.depth.shape[1:])
    log_p, log_phi = angle.log_probs(logits, mean, batch, keep, sigma)
    loss = -((log_p + angle.factor(sigma) * log_phi) * adv).sum() / len(adv_all)
    return loss, (logits, mean, batch, keep, adv, log_p)


def pg_step(model: HybridActor, optimizer: torch.optim.Optimizer, batch: Batch, phase: str,
            sigma: float, angle: AngleTerm = AngleTerm(), gamma: float = 1.0, baseline: str = "batch") -> dict:
    """Eqs. 4-5: loss = -mean_i (log pi(p_i|s_i) + w log pi(phi_i|s_i, p_i)) * A_i, one optimizer step."""
    adv_all = advantages(batch, phase, gamma, baseline)
    model.train()
    loss, parts = policy_loss(model, batch, adv_all, sigma, angle)
    if loss is None:
        return _step_without_signal(model, optimizer, adv_all)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return {"loss": loss.item(), "mean_advantage": float(adv_all.mean()), **_diagnostics(*parts)}


def _step_without_signal(model: HybridActor, optimizer: torch.optim.Optimizer, adv_all: np.ndarray) -> dict:
    """No grasp carries signal; Adam still steps on its momentum, as a zero loss would make it."""
    optimizer.zero_grad(set_to_none=True)
    for p in model.parameters():
        if p.requires_grad:
            p.grad = torch.zeros_like(p)
    optimizer.step()
    return {"loss": 0.0, "mean_advantage": float(adv_all.mean()), "position_entropy": None, "mean_log_p": None,
            "active": 0, "angle_error": None}


@torch.no_grad()
def _diagnostics(logits, mean, batch: Batch, keep: np.ndarray, adv: torch.Tensor, log_p: torch.Tensor) -> dict:
    """The position map's entropy, and how far the angle map is, at the grasps' pixels, from the angles the
    update pulls it towards."""
    entropy = -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1).mean()
    pixel = torch.as_tensor(batch.pixel[keep], dtype=torch.long)
    phi = torch.as_tensor(batch.angle[keep], dtype=torch.float32)
    off = wrap(phi - mean.gather(1, pixel[:, None])[:, 0]).abs()[adv > 0]
    return {"position_entropy": entropy.item(), "mean_log_p": log_p.mean().item(), "active": int(keep.size),
            "angle_error": off.mean().item() if off.numel() else None}
