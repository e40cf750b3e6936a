"""The hybrid actor-critic (the paper's future work, section 6): a critic Q(s, p, phi) over the hybrid action
and a deterministic angle actor x(s), in the spirit of P-DQN / MP-DQN (Xiong et al. 2018; Bester et al.
2019) with DDPG's actor update.

One encoder (H-PG's, section 4.3) gives a feature map; both heads read the features at a pixel, bilinearly
sampled, so a head at a pixel is the same function whether it is asked for one logged pixel or the whole
image:

- actor: x_p(s) = atan2(s, c) / 2 from the two channels (c, s) ~ (cos 2phi, sin 2phi) (the vector form
  that works for H-PG);
- critic: Q(s, p, phi) = Q_max * sigmoid(z), z from three per-pixel layers over the features at p and
  (cos 2phi, sin 2phi): every pixel its own pass (MP-DQN's multi-pass at no extra cost), jaw symmetry
  (phi and phi + pi are one grasp) built in. Q_max = 1 / (1 - gamma) bounds the return of 0/1 rewards.

Greedy action: p* = argmax_p Q(s, p, x_p(s)), phi* = x_{p*}(s). docs/hac.md says what the papers leave open
and how each choice was made.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, PlannerSettings, check_depth, register
from hybridgrasp.policies.checkpoint import WEIGHTS, load_weights
from hybridgrasp.policies.hpg import INPUT_SCALE, Encoder, wrap
from hybridgrasp.policies.nets import load_model, preprocess
from hybridgrasp.sim.grasp import Grasp

ARCHITECTURE = "hybrid-actor-critic"


def _mlp(cin: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden),
                         nn.ReLU(inplace=True), nn.Linear(hidden, out))


def angle_code(phi: torch.Tensor) -> torch.Tensor:
    """(..., ) angles -> (..., 2): (cos 2phi, sin 2phi), the same for phi and phi + pi."""
    return torch.stack([torch.cos(2 * phi), torch.sin(2 * phi)], dim=-1)


class HybridCritic(nn.Module):
    """Encoder, angle actor and critic; ``q_max`` scales the critic's sigmoid to the return's range."""

    def __init__(self, hidden: int = 64, upsample: str = "resize", q_max: float = 1.0) -> None:
        super().__init__()
        self.encoder = Encoder(upsample)
        self.actor = _mlp(128, hidden, 2)
        self.critic = _mlp(128 + 2, hidden, 1)
        self.q_max = float(q_max)
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        for last in (self.actor[-1], self.critic[-1]):  # small outputs at the start: Q near q_max / 2
            nn.init.normal_(last.weight, std=1e-3)
        self.memory_format = torch.channels_last  # as H-PG's actor: a training step 1.2-1.4x faster on the CPU
        self.to(memory_format=self.memory_format)

    def features(self, depth: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) zero-mean depth -> (N, 128, H/4, W/4) features."""
        return self.encoder((depth * INPUT_SCALE).contiguous(memory_format=self.memory_format))

    @staticmethod
    def at(features: torch.Tensor, pixel: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
        """Features (N, C) at row-major pixels (N,) of an H x W image, bilinearly sampled at the pixel centre
        (what ``interpolate(..., align_corners=False)`` gives there)."""
        h, w = shape
        u, v = (pixel % w).to(features.dtype), torch.div(pixel, w, rounding_mode="floor").to(features.dtype)
        grid = torch.stack([(2 * u + 1) / w - 1, (2 * v + 1) / h - 1], dim=-1)[:, None, None, :]
        sampled = nn.functional.grid_sample(features, grid, mode="bilinear", padding_mode="border",
                                            align_corners=False)
        return sampled[:, :, 0, 0]

    @staticmethod
    def points(features: torch.Tensor) -> torch.Tensor:
        """(N, C, h, w) features -> (N, h*w, C): every pixel of the grid as a point, row-major."""
        n, c = features.shape[:2]
        return features.permute(0, 2, 3, 1).reshape(n, -1, c)

    def angle_of(self, point_features: torch.Tensor) -> torch.Tensor:
        c, s = self.actor(point_features).unbind(-1)
        return 0.5 * torch.atan2(s, c)

    def q_logit(self, point_features: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        return self.critic(torch.cat([point_features, angle_code(phi)], dim=-1))[..., 0]

    def grid(self, features: torch.Tensor, shape: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Q(s, p, x_p(s)) and x_p(s) at every pixel: (N, H*W) each. ``shape`` None: at the features' own
        resolution (the critic's target takes its max there: 16x fewer pixels, docs/hac.md)."""
        z, phi = self.grid_logits(features, shape)
        return self.q_max * torch.sigmoid(z), phi

    def grid_logits(self, features: torch.Tensor, shape: tuple[int, int] | None = None):
        """The critic's logit z (Q = Q_max sigmoid(z)) and x_p(s) at every pixel. The greedy pixel is the argmax
        of z: where Q saturates in float32 (z above about 17) sigmoid ties, z does not."""
        if shape is not None:
            features = nn.functional.interpolate(features, size=shape, mode="bilinear", align_corners=False)
        points = self.points(features)
        phi = self.angle_of(points)
        return self.q_logit(points, phi), phi

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 1, H, W) zero-mean depth -> the greedy maps: Q (N, H*W) and the actor's angle (N, H*W)."""
        return self.grid(self.features(depth), tuple(depth.shape[-2:]))


TARGET_WEIGHTS = "target.safetensors"
"""The target network's weights in a run directory, beside the online network's ``model.safetensors``."""
ACT_WITH = ("online", "target")
"""Which network a run's greedy policy acts with (its config.json's ``act_with``; online when absent)."""


def load_critic(run: Path) -> tuple[HybridCritic, dict]:
    """The network a `train hac` run acts with: the online one, or (``act_with`` target) the target network."""
    return load_model(run, ARCHITECTURE, lambda c: HybridCritic(hidden=int(c.get("hidden", 64)),
                                                                 upsample=str(c.get("upsample", "resize")),
                                                                 q_max=float(c.get("q_max", 1.0))),
                      lambda c: TARGET_WEIGHTS if c.get("act_with") == "target" else WEIGHTS)


class ActorCriticPlanner(Planner):
    """The greedy action of the actor-critic; its Q map is the position map (scaled to sum 1, as every
    planner's) and x the angle map. While training (``configure``): with probability epsilon the heuristic
    plans (source "exploration"), otherwise the greedy pixel with the angle perturbed by N(0, sigma)."""

    name = "hac"

    def __init__(self, context: PlannerContext, model: HybridCritic | None = None) -> None:
        from hybridgrasp.policies.heuristic import HeuristicPlanner

        self.camera = context.camera
        if model is None:
            if context.checkpoint is None:
                raise UserError("the hac policy needs a checkpoint (a `hybridgrasp train hac` run directory)")
            model, _ = load_critic(context.checkpoint)
        self.model = model.eval()
        self.explorer = HeuristicPlanner(context)
        self.epsilon, self.sigma, self.version = 0.0, 0.0, None

    def configure(self, settings: PlannerSettings) -> None:
        self.epsilon = 0.0 if settings.greedy else settings.epsilon
        self.sigma = 0.0 if settings.greedy or settings.sigma is None else settings.sigma
        weights = settings.weights
        if weights is not None and weights.version != self.version:
            if weights.state is not None:
                self.model.load_state_dict(weights.state)
            else:
                load_weights(weights.run, self.model)
            self.version = weights.version

    @torch.inference_mode()
    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Q(s, p, x_p(s)), x_p(s) and the critic's logit, H x W each."""
        x = preprocess(depth)
        z, phi = self.model.grid_logits(self.model.features(x), tuple(x.shape[-2:]))
        z = z[0].reshape(depth.shape)
        q = self.model.q_max * torch.sigmoid(z)
        return q.numpy(), phi[0].reshape(depth.shape).numpy().astype(np.float32), z.numpy()

    def score(self, depth: np.ndarray) -> np.ndarray:
        """The planner's own value of the grasp at each pixel, comparable across images: Q(s, p, x_p(s))."""
        return self.maps(depth)[0]

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        if self.epsilon > 0 and rng.random() < self.epsilon:
            plan = self.explorer.plan(depth, rng)
            return GraspPlan(plan.grasp, plan.position_probability, plan.angle, source="exploration")
        q, angles, z = self.maps(depth)
        index = int(np.argmax(z))
        angle = float(angles.reshape(-1)[index])
        if self.sigma > 0:
            angle = float(wrap(torch.tensor(angle + self.sigma * rng.standard_normal())))
        total = float(q.sum())
        position = (q / total if total > 0 else np.full(q.shape, 1.0 / q.size)).astype(np.float32)
        return GraspPlan(Grasp.from_index(index, angle, depth.shape[1]), position, angles)


@register("hac")
def _hac(context: PlannerContext) -> ActorCriticPlanner:
    return ActorCriticPlanner(context)


def q_max_for(gamma: float) -> float:
    """The largest return of 0/1 rewards under discount gamma < 1 (1 for one-step episodes)."""
    return 1.0 / (1.0 - gamma) if gamma < 1.0 else 1.0

