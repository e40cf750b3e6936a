"""The paper's hybrid policy (sections 4.1 and 4.3): a fully convolutional actor over (pixel, angle).

p ~ Categorical(softmax(M_p)) over all H*W pixels; phi ~ Normal(M_phi[p], sigma), wrapped into
[-pi/2, pi/2) (jaws are symmetric, so phi and phi + pi are the same grasp);
log pi(a|s) = log pi(p|s) + log pi(phi|s, p) (Eq. 1). The network (``HybridActor``) is separate from the
planner that samples from it. See docs/hpg.md for the choices the paper leaves open.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridgrasp.config import require_choice
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, PlannerSettings, check_depth, register
from hybridgrasp.policies.checkpoint import load_weights
from hybridgrasp.policies.nets import load_model, preprocess
from hybridgrasp.sim.grasp import Grasp

ARCHITECTURE = "hybrid-actor"
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
INPUT_SCALE = 20.0  # per metre: the network sees depth relief in units of 5 cm


def _down(cin: int, cout: int, k: int) -> nn.Sequential:
    """Convolution, ReLU and 2x2 max-pool; pooled before the ReLU, which gives the same output (both are
    monotone) on a quarter of the values (`bench model` variant relu_first measures the paper's order)."""
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2), nn.MaxPool2d(2), nn.ReLU(inplace=True))


def _dilated(cin: int, cout: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 5, padding=2 * d, dilation=d), nn.ReLU(inplace=True))


UPSAMPLING = ("transposed", "resize")
ANGLE_CHANNELS = {"tanh": 1, "vector": 2}
"""The angle means (`--angle`) and how many channels the angle head gives each."""
ANGLE_MEANS = tuple(ANGLE_CHANNELS)


def _up(cin: int, cout: int, upsample: str) -> nn.Sequential:
    """Double the resolution with a 3x3 kernel: the paper's stride-2 transposed convolution, or (``resize``,
    our documented deviation) nearest-neighbour doubling then a 3x3 convolution, which has the same kernel
    and parameter count but covers every output pixel with the same number of taps: a stride-2, 3x3
    transposed convolution does not (Odena et al. 2016), and stacked twice it leaves a lattice of bright
    points in the position map with a period of 8 pixels at 128 px (experiments/NOTEBOOK.md, Figure 5)."""
    if upsample == "resize":
        return nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(cin, cout, 3, padding=1),
                             nn.ReLU(inplace=True))
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1), nn.ReLU(inplace=True))


def _head(cin: int, hidden: int, out: int = 1) -> nn.Sequential:
    """Three per-pixel fully connected layers (1x1 convolutions), ReLU between, one output channel (two
    for the angle head of ``--angle vector``)."""
    return nn.Sequential(nn.Conv2d(cin, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, hidden, 1),
                         nn.ReLU(inplace=True), nn.Conv2d(hidden, out, 1))


class Encoder(nn.Module):
    """Four downsampling layers (kernels 11, 5, 5, 5; inputs 1, 64, 64, 128; ReLU + 2x2 max-pool), two dilated
    5x5 layers (dilation 2, 4; 128 -> 128 -> 256) and two stride-2 3x3 transposed convolutions (256 -> 128 -> 128)."""

    STRIDE = 4
    """The features are this many times smaller than the image a side (four halvings, two doublings)."""

    def __init__(self, upsample: str = "transposed") -> None:
        super().__init__()
        require_choice("upsample", upsample, UPSAMPLING)
        self.down = nn.Sequential(_down(1, 64, 11), _down(64, 64, 5), _down(64, 128, 5), _down(128, 128, 5))
        self.dilated = nn.Sequential(_dilated(128, 128, 2), _dilated(128, 256, 4))
        self.up = nn.Sequential(_up(256, 128, upsample), _up(128, 128, upsample))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.up(self.dilated(self.down(x)))


class HybridActor(nn.Module):
    """Encoder plus the two actor heads: position logits M_p and angle mean M_phi, both H x W.

    Weights start He-normal with zero biases (PyTorch's default init lets the biases of this plain ten-layer
    ReLU stack drown the input: the maps come out independent of the image), and the zero-mean depth is
    scaled by INPUT_SCALE so that centimetre reliefs are of order one."""

    def __init__(self, hidden: int = 64, upsample: str = "transposed", angle: str = "tanh") -> None:
        super().__init__()
        require_choice("angle", angle, ANGLE_MEANS)
        self.angle = angle
        self.encoder = Encoder(upsample)
        self.position_head = _head(128, hidden)
        self.angle_head = _head(128, hidden, ANGLE_CHANNELS[angle])
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
                nn.init.zeros_(module.bias)
        self.memory_format = torch.channels_last  # `bench model`: 1.3x inference, 1.4x training on 2 cores
        self.to(memory_format=self.memory_format)

    def forward(self, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 1, H, W) zero-mean depth -> logits (N, H*W) and angle means in [-pi/2, pi/2), (N, H*W)."""
        return self.heads(self.features(depth), depth.shape[-2:])

    def features(self, depth: torch.Tensor) -> torch.Tensor:
        """The encoder's features of (N, 1, H, W) zero-mean depth: what both heads read."""
        return self.encoder((depth * INPUT_SCALE).contiguous(memory_format=self.memory_format))

    def heads(self, features: torch.Tensor, size) -> tuple[torch.Tensor, torch.Tensor]:
        """The two heads on encoder features, at the image's size (H, W): logits and angle means, each (N, H*W)."""
        n, (h, w) = features.shape[0], size
        both = torch.cat([self.position_head(features), self.angle_head(features)], dim=1)
        both = nn.functional.interpolate(both, size=(h, w), mode="bilinear", align_corners=False)
        logits = both[:, 0].reshape(n, h * w)
        return logits, angle_mean(both[:, 1:].reshape(n, -1, h * w), self.angle)


def wrap(angle: torch.Tensor) -> torch.Tensor:
    """The same jaw line with its angle in [-pi/2, pi/2)."""
    return torch.remainder(angle + math.pi / 2, math.pi) - math.pi / 2


def angle_mean(raw: torch.Tensor, kind: str) -> torch.Tensor:
    """M_phi (N, HW) from the angle head's output (N, C, HW). "tanh" (the paper's): (pi/2) tanh of the one
    channel, bounded in (-pi/2, pi/2). "vector" (our deviation, two channels): the head gives
    (cos 2phi, sin 2phi) unnormalised and M_phi = atan2(s, c) / 2, so the mean map is continuous where the jaw
    line turns through +-pi/2: a scalar map cannot be, round an object whose grasp line turns a full half-turn
    (GG-CNN's encoding). A third mean, one channel read as an angle on the circle of jaw lines, learnt worse
    (its unbounded output winds up) and was removed (experiments/NOTEBOOK.md)."""
    if kind == "vector":
        return 0.5 * torch.atan2(raw[:, 1], raw[:, 0])
    return (math.pi / 2) * torch.tanh(raw[:, 0])


def normal_log_density(d: torch.Tensor, sigma: float) -> torch.Tensor:
    """log N(d; 0, sigma): the angle density at (wrapped) differences d from the mean."""
    return -0.5 * (d / sigma) ** 2 - math.log(sigma) - LOG_SQRT_2PI


def position_log_prob(logits: torch.Tensor, pixel: torch.Tensor) -> torch.Tensor:
    """log pi(p|s) of pixels p under softmax(M_p) over all H*W pixels."""
    return torch.log_softmax(logits, dim=-1).gather(1, pixel[:, None])[:, 0]


def hybrid_log_prob(logits: torch.Tensor, mean: torch.Tensor, pixel: torch.Tensor, angle: torch.Tensor,
                    sigma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """log pi(p|s) and log pi(phi|s, p) (Eq. 1b) of actions (pixel, angle); the angle term uses the Normal
    density of the wrapped difference phi - M_phi[p], exact up to the (negligible for sigma <= 0.5) mass of
    the other windings."""
    mu = mean.gather(1, pixel[:, None])[:, 0]
    return position_log_prob(logits, pixel), normal_log_density(wrap(angle - mu), sigma)


def load_actor(run: Path) -> tuple[HybridActor, dict]:
    """The trained hybrid actor of a ``train hpg|vpg`` run directory, in eval mode."""
    return load_model(run, ARCHITECTURE, lambda c: HybridActor(hidden=int(c.get("hidden", 64)),
                                                                 upsample=str(c.get("upsample", "transposed")),
                                                                 angle=str(c.get("angle", "tanh"))))


class HybridPlanner(Planner):
    """Samples (p, phi) from the hybrid policy, or takes the argmax pixel and mean angle (greedy)."""

    def __init__(self, context: PlannerContext, name: str, model: HybridActor | None = None,
                 sigma: float | None = None) -> None:
        self.name = name
        self.camera = context.camera
        if model is None:
            if context.checkpoint is None:
                raise UserError(f"the {name} policy needs a checkpoint (a `hybridgrasp train {name}` run directory)")
            model, config = load_actor(context.checkpoint)
            sigma = float(config.get("sigma", 0.1))
        self.model = model
        self.sigma = 0.1 if sigma is None else sigma
        self.greedy = not context.sample

    @torch.inference_mode()
    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        logits, mean = self.model(preprocess(depth))
        probability = torch.softmax(logits[0], dim=-1).reshape(depth.shape)
        return probability.numpy().astype(np.float32), mean[0].reshape(depth.shape).numpy().astype(np.float32)

    def score(self, depth: np.ndarray) -> np.ndarray:
        """The planner's own value of the grasp at each pixel, comparable across images: pi(p|s)."""
        return self.maps(depth)[0]

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        probability, angles = self.maps(depth)
        flat = probability.reshape(-1).astype(np.float64)
        if self.greedy:
            index, angle = int(flat.argmax()), float(angles.reshape(-1)[int(flat.argmax())])
        else:
            index = int(rng.choice(flat.size, p=flat / flat.sum()))
            angle = float(wrap(torch.tensor(angles.reshape(-1)[index] + self.sigma * rng.standard_normal())))
        return GraspPlan(Grasp.from_index(index, angle, depth.shape[1]), probability, angles, sampled=not self.greedy)


@register("hpg")
def _hpg(context: PlannerContext) -> HybridPlanner:
    return HybridPlanner(context, "hpg")


@register("vpg")
def _vpg(context: PlannerContext) -> HybridPlanner:
    return HybridPlanner(context, "vpg")


class EpsilonGreedyPlanner(Planner):
    """Training-time behaviour (section 3): with probability epsilon the heuristic plans the grasp
    (source "exploration"), otherwise the hybrid policy samples it. Its checkpoint is the run being trained
    (its architecture and first weights); ``configure`` hands it each iteration's weights."""

    name = "hpg-explore"

    def __init__(self, context: PlannerContext) -> None:
        from hybridgrasp.policies.heuristic import HeuristicPlanner

        if context.checkpoint is None:
            raise UserError("the hpg-explore policy needs a checkpoint (the run directory being trained)")
        self.policy = HybridPlanner(PlannerContext(context.camera, context.gripper, context.checkpoint,
                                                   sample=True), "hpg")
        self.explorer = HeuristicPlanner(context)
        self.epsilon = 1.0
        self.version = None

    def configure(self, settings: PlannerSettings) -> None:
        """Per-iteration settings: epsilon, sigma, greedy, and new weights (loaded when their version changes)."""
        self.epsilon = settings.epsilon
        if settings.sigma is not None:
            self.policy.sigma = settings.sigma
        self.policy.greedy = settings.greedy
        weights = settings.weights
        if weights is not None and weights.version != self.version:
            if weights.state is not None:
                self.policy.model.load_state_dict(weights.state)
            else:
                load_weights(weights.run, self.policy.model)
            self.version = weights.version

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        if not self.policy.greedy and rng.random() < self.epsilon:
            # The heuristic's own maps explain an exploration grasp (and spare a network pass).
            plan = self.explorer.plan(depth, rng)
            return GraspPlan(plan.grasp, plan.position_probability, plan.angle, source="exploration")
        return self.policy.plan(depth, rng)


@register("hpg-explore")
def _explore(context: PlannerContext) -> EpsilonGreedyPlanner:
    return EpsilonGreedyPlanner(context)
