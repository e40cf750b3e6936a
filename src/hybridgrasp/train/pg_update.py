"""One REINFORCE step of the hybrid policy (Eqs. 4-7), and the encoder freeze of H-PG's second phase."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from hybridgrasp.policies.hpg import HybridActor, hybrid_log_prob, normal_log_density, position_log_prob, wrap
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.policies.returns import centred, reward_to_go
from hybridgrasp.sim.grasp import wrap_angle

PRETRAIN, FROZEN = "reward-to-go", "frozen-centred"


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


def augment(batch: Batch, rng: np.random.Generator) -> Batch:
    """Each grasp mirrored at random and turned by a random number of quarter turns, its pixel and jaw angle
    with it: the bin is square and centred under a camera looking straight down, so each of these eight
    symmetries maps a scene and grasp to another that the simulator would score alike (GGCNN's training
    augments the same way). phi is the jaw line's direction (cos phi, sin phi) in (u, v): a mirror in u
    sends it to -phi, a quarter turn of np.rot90 to phi - pi/2."""
    n, h, w = batch.depth.shape
    if h != w:
        raise ValueError(f"augment needs square images, got {h}x{w}")
    depth, angle = batch.depth.copy(), batch.angle.astype(np.float64).copy()
    v, u = np.divmod(batch.pixel.astype(np.int64), w)
    turns, mirror = rng.integers(4, size=n), rng.random(n) < 0.5
    for i in range(n):
        image = depth[i]
        if mirror[i]:
            image, u[i], angle[i] = image[:, ::-1], w - 1 - u[i], -angle[i]
        for _ in range(turns[i]):
            image, (v[i], u[i]), angle[i] = np.rot90(image), (w - 1 - u[i], v[i]), angle[i] - math.pi / 2
        depth[i] = image
    return replace(batch, depth=depth, pixel=v * w + u, angle=wrap_angle(angle).astype(batch.angle.dtype))


def advantages(batch: Batch, phase: str) -> np.ndarray:
    """Eq. 6 (reward-to-go within each episode); in the frozen phase, Eq. 7 (centred on the batch mean)."""
    out = np.zeros(len(batch.reward))
    for episode in np.unique(batch.episode):
        idx = np.nonzero(batch.episode == episode)[0]
        out[idx] = reward_to_go(batch.reward[idx])
    return centred(out) if phase == FROZEN else out


def freeze_encoder(model: HybridActor) -> None:
    """Section 4.2: after the switch only the two actor heads learn."""
    for p in model.encoder.parameters():
        p.requires_grad_(False)
        p.grad = None  # a stale gradient would let Adam keep moving it


ANGLE_STEPS = ("score", "natural")
ANGLE_TARGETS = ("pixel", "footprint")
"""Where the angle term of the update reads M_phi: at the grasp's pixel (Eq. 4) or over its jaw footprint."""


@dataclass(frozen=True)
class JawFootprint:
    """The pixels an angle label covers under ``--angle-target footprint``: the grasp's jaw footprint, the
    oriented rectangle GGCNN's targets are drawn on (the centre third of the jaw span, the pad width across,
    scaled by the depth at the pixel), ~7 x 6 px at 128 px."""

    camera: object
    """The camera (its metres per pixel at a depth)."""
    gripper: object
    """The gripper (jaw span and pad width)."""

    def weights(self, depth: np.ndarray, pixel: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """(N, H*W) float32: each grasp's footprint, normalised to sum to one."""
        from hybridgrasp.datasets.ggcnn import Footprint, footprint_mask

        n, h, w = depth.shape
        out = np.zeros((n, h * w), np.float32)
        for i, (index, phi) in enumerate(zip(pixel, angle, strict=True)):
            v, u = divmod(int(index), w)
            mask = footprint_mask((h, w), u, v, float(phi),
                                  Footprint.of_jaws(self.camera, self.gripper, float(depth[i, v, u])))
            out[i] = mask.reshape(-1) / mask.sum()
        return out


def footprint_log_prob(mean: torch.Tensor, weights: torch.Tensor, angle: torch.Tensor, sigma: float) -> torch.Tensor:
    """sum_k w_k log N(phi; M_phi[k], sigma) over each grasp's footprint pixels k: the angle term of Eq. 4
    read at every pixel the jaws cover rather than at the one sampled (our deviation, GGCNN-style dense
    angle supervision; with weights one-hot at the pixel it is log pi(phi|s, p) exactly)."""
    return (weights * normal_log_density(wrap(angle[:, None] - mean), sigma)).sum(-1)


@dataclass(frozen=True)
class AngleTerm:
    """How the update weighs and reads the angle term of Eq. 4 (`train hpg|vpg --angle-step, --angle-weight,
    --angle-target`); the default is Eq. 4 as written."""

    step: str = "score"
    """'score' (w = 1) or 'natural' (w = sigma^2)."""
    weight: float = 1.0
    """A further factor on w (1: none)."""
    footprint: JawFootprint | None = None
    """Read M_phi over each grasp's jaw footprint (None: at its pixel)."""

    def factor(self, sigma: float) -> float:
        return (sigma ** 2 if self.step == "natural" else 1.0) * self.weight


def pg_step(model: HybridActor, optimizer: torch.optim.Optimizer, batch: Batch, phase: str,
            sigma: float, angle: AngleTerm = AngleTerm()) -> dict:
    """loss = -mean_i (log pi(p_i|s_i) + w log pi(phi_i|s_i, p_i)) * A_i, one optimizer step.

    w = 1 ("score", Eq. 4 as written) or sigma^2 ("natural"), times `angle.weight`. The Normal mean's Fisher
    information is 1/sigma^2, so the score's gradient (phi - mu)/sigma^2 times sigma^2 is the natural gradient, an angle
    error in radians. With w = 1 the angle term outweighs the position term in the shared encoder's gradient
    by about 1/sigma^2 (6 to 100 over the sigma schedule). With `angle.footprint`, the angle term is averaged
    over each grasp's jaw footprint (`footprint_log_prob`) instead of read at its pixel alone."""
    adv_all = advantages(batch, phase)
    # A grasp whose advantage is zero (a failure under Eq. 6) adds nothing to the gradient: leave it out of
    # the forward and backward passes, keeping the mean over the whole batch (the same step, exactly).
    keep = np.flatnonzero(adv_all != 0)
    if keep.size == 0:  # no signal; Adam still steps on its momentum, as a zero loss would make it
        optimizer.zero_grad(set_to_none=True)
        for p in model.parameters():
            if p.requires_grad:
                p.grad = torch.zeros_like(p)
        optimizer.step()
        return {"loss": 0.0, "mean_advantage": float(adv_all.mean()), "position_entropy": None,
                "mean_log_p": None, "active": 0, "angle_error": None}
    adv = torch.as_tensor(adv_all[keep], dtype=torch.float32)
    model.train()
    logits, mean = model(preprocess(batch.depth[keep]))
    pixel = torch.as_tensor(batch.pixel[keep], dtype=torch.long)
    phi = torch.as_tensor(batch.angle[keep], dtype=torch.float32)
    if angle.footprint is None:
        log_p, log_phi = hybrid_log_prob(logits, mean, pixel, phi, sigma)
    else:
        weights = angle.footprint.weights(batch.depth[keep], batch.pixel[keep], batch.angle[keep])
        log_p, log_phi = position_log_prob(logits, pixel), footprint_log_prob(mean, torch.from_numpy(weights),
                                                                               phi, sigma)
    loss = -((log_p + angle.factor(sigma) * log_phi) * adv).sum() / len(adv_all)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    with torch.no_grad():
        entropy = -(torch.softmax(logits, -1) * torch.log_softmax(logits, -1)).sum(-1).mean()
        # How far the angle map is, at the grasp's pixel, from the angles the update pulls it towards.
        pulled = adv > 0
        off = wrap(phi - mean.gather(1, pixel[:, None])[:, 0]).abs()[pulled]
    return {"loss": loss.item(), "mean_advantage": float(adv_all.mean()), "position_entropy": entropy.item(),
            "mean_log_p": log_p.mean().item(), "active": int(keep.size),
            "angle_error": off.mean().item() if off.numel() else None}
