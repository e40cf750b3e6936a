"""The equivariant hybrid learner's model and planner (``equi``): where from q1, how from q2.

A grasp is the paper's hybrid action: the pixel is the best of q1's map (the predicted success of grasping
there), the jaw angle the maximiser of q2's continuous Q(phi) on a crop centred on that pixel
(``equi_nets``). Pixels less than ``MIN_HEIGHT`` above the bin floor are not candidates: the floor's depth
follows from the camera's pose, so this uses no knowledge of the objects. The networks are trained online from
the planner's own attempts by ``hybridgrasp train equi`` (docs/equi.md).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage
from torch import nn

from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, check_depth, register, shipped_checkpoint
from hybridgrasp.policies.checkpoint import load_weights, read_config
from hybridgrasp.policies.equi_nets import ANGLE_GRID, AngleNet, PixelNet, best_angle, export, fourier_grid
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim.grasp import Grasp

ARCHITECTURE = "equi"
MIN_HEIGHT = 0.005
"""Metres above the bin floor below which a pixel is not a grasp candidate (Zhu et al.'s heightmap threshold)."""
ANGLE_MAP_PIXELS = 16
"""The angle map is q2's best angle at this many of q1's best candidate pixels, taken best first at least
``ANGLE_MAP_SPACING`` pixels apart; every other pixel takes the angle of the nearest of them. The grasp itself is
always at one of them (``--avoid-retries``' next choice is within the spacing of one)."""
ANGLE_MAP_SPACING = 4
JOINT_GRID = ANGLE_GRID[::6]
"""The joint map values each pixel at the best of these angles (3 degrees apart; the chosen pixel's angle is then
refined as q2's is)."""


@dataclass(frozen=True)
class EquiNetConfig:
    """The two networks' shape, written to ``config.json`` and read back to rebuild them."""

    group: int = 8
    """Rotations of the cyclic group C_N both networks are equivariant to (1: none, plain convolutions)."""
    pixel_widths: tuple[int, ...] = (8, 16, 32, 32)
    """Regular fields of q1's U-Net at each of its four scales."""
    angle_widths: tuple[int, ...] = (8, 16, 32)
    """Regular fields of q2's three scales."""
    crop: int = 32
    """Side of q2's crop in pixels (about 12 cm at the floor; the jaws open 8.5 cm)."""
    angle_bins: int = 0
    """0: the jaw angle is continuous (Q(phi)'s maximiser); K > 0: it is the best of K angles pi/K apart (the
    ablation of the continuous angle)."""
    joint: bool = False
    """One joint map instead of the two stages (the ablation of the pixel-then-angle action): q1's U-Net gives
    every pixel its own Q(phi), a pixel's value is its best angle's, and there is no q2 (``crop`` unused)."""

    def angles(self) -> torch.Tensor:
        """The angles the planner chooses among: the half-degree grid (refined by ``best_angle``), or the K bins."""
        if self.angle_bins:
            return torch.arange(self.angle_bins, dtype=torch.float32) * (math.pi / self.angle_bins) - math.pi / 2
        return ANGLE_GRID

    def validate(self) -> None:
        if isinstance(self.group, bool) or not isinstance(self.group, int) or not 1 <= self.group <= 32:
            raise ValueError(f"group must be the order N of C_N, an integer in [1, 32], got {self.group}")
        if len(self.pixel_widths) < 2 or any(w < 1 for w in self.pixel_widths):
            raise ValueError(f"pixel_widths must be two or more positive field counts, got {self.pixel_widths}")
        if len(self.angle_widths) < 1 or any(w < 1 for w in self.angle_widths):
            raise ValueError(f"angle_widths must be positive field counts, got {self.angle_widths}")
        if isinstance(self.angle_bins, bool) or not isinstance(self.angle_bins, int) or not 0 <= self.angle_bins <= 360:
            raise ValueError(f"angle_bins must be 0 (continuous) or a count of bins up to 360, got {self.angle_bins}")
        if not isinstance(self.joint, bool):
            raise ValueError(f"joint must be true or false, got {self.joint!r}")
        if self.crop < 8 or self.crop % (2 ** len(self.angle_widths)):
            raise ValueError(f"crop must be a multiple of {2 ** len(self.angle_widths)} (q2 halves it "
                             f"{len(self.angle_widths)} times), got {self.crop}")

    @classmethod
    def from_json(cls, data: dict) -> EquiNetConfig:
        try:
            net = cls(group=int(data["group"]), pixel_widths=tuple(int(w) for w in data["pixel_widths"]),
                      angle_widths=tuple(int(w) for w in data["angle_widths"]), crop=int(data["crop"]),
                      angle_bins=int(data.get("angle_bins", 0)), joint=data.get("joint", False))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"an equi checkpoint's config.json has no valid network shape ({exc})") from None
        net.validate()
        return net


class EquiModel(nn.Module):
    """q1 and q2 together: the state dict one checkpoint holds."""

    def __init__(self, net: EquiNetConfig = EquiNetConfig()) -> None:
        super().__init__()
        net.validate()
        self.net = net
        with warnings.catch_warnings():  # e2cnn's basis expansion indexes with uint8 masks (deprecated by torch)
            warnings.simplefilter("ignore", UserWarning)
            self.pixel = PixelNet(net.group, net.pixel_widths, harmonics=net.joint)
            self.angle = None if net.joint else AngleNet(net.group, net.angle_widths)

    def state_dict(self, *args, **kwargs):
        """The learnt parameters only: e2cnn's buffers (sampled filter bases, expanded filters) follow from the
        architecture and the parameters, and share memory across layers, so they are rebuilt, not stored."""
        names = {name for name, _ in self.named_parameters()}
        return {k: v for k, v in super().state_dict(*args, **kwargs).items() if k in names}

    def load_state_dict(self, state, strict: bool = True, assign: bool = False):
        names = {name for name, _ in self.named_parameters()}
        if strict and set(state) != names:
            missing, unexpected = sorted(names - set(state)), sorted(set(state) - names)
            raise RuntimeError(f"equi state dict: missing {missing[:3]}, unexpected {unexpected[:3]}")
        result = super().load_state_dict(state, strict=False, assign=assign)
        self.train(self.training)  # e2cnn caches expanded filters in eval mode: expand them from these weights
        return result

    def pixel_values(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) zero-mean depth -> (N, H, W) predicted success of a grasp at each pixel (joint map: at
        its best angle of ``JOINT_GRID``, or of the bins)."""
        if self.net.joint:
            grid = self.net.angles() if self.net.angle_bins else JOINT_GRID
            return fourier_grid(self.coefficient_map(x).permute(0, 2, 3, 1), grid).max(dim=-1).values
        q = self.pixel.forward(x)
        return nn.functional.interpolate(q, size=x.shape[-2:], mode="bilinear", align_corners=False)[:, 0]

    def coefficient_map(self, x: torch.Tensor) -> torch.Tensor:
        """Joint map: (N, 1, H, W) -> (N, 1 + 2 * HARMONICS, H, W) coefficients of each pixel's Q(phi)."""
        q = self.pixel.forward(x)
        return nn.functional.interpolate(q, size=x.shape[-2:], mode="bilinear", align_corners=False)

    def angle_coefficients(self, crops: torch.Tensor) -> torch.Tensor:
        """(N, 1, S, S) crops -> (N, 1 + 2 * HARMONICS) coefficients of Q(phi)."""
        return self.angle.forward(crops)

    def coefficients_at(self, x: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """(len(u), 1 + 2 * HARMONICS) coefficients of Q(phi) at pixels (u, v) of ``x`` (one image, or one per
        pixel): q2's on the crops there, or the joint map's."""
        if not self.net.joint:
            return self.angle_coefficients(crops(x.expand(len(u), -1, -1, -1), u, v, self.net.crop))
        q = self.coefficient_map(x)
        batch = torch.arange(len(u)) if q.shape[0] == len(u) else torch.zeros(len(u), dtype=torch.long)
        return q[batch, :, v, u]

    def export(self) -> EquiModel:
        """This model with plain torch layers, for evaluation (in place)."""
        export(self.pixel)
        if self.angle is not None:
            export(self.angle)
        return self.eval()


def crops(x: torch.Tensor, u: torch.Tensor, v: torch.Tensor, size: int) -> torch.Tensor:
    """(N, 1, size, size) windows of (N, 1, H, W) images centred on pixels (u, v) (the window's centre falls half
    a pixel up and left of the pixel's centre); beyond the border the image's edge values repeat."""
    half = size // 2
    padded = nn.functional.pad(x, (half, half, half, half), mode="replicate")
    rows = (v[:, None] + torch.arange(size)[None, :])  # padded coordinates: v - half + half + i
    cols = (u[:, None] + torch.arange(size)[None, :])
    batch = torch.arange(x.shape[0])[:, None, None]
    return padded[batch, 0, rows[:, :, None], cols[:, None, :]][:, None]


def candidates(depth: np.ndarray, floor_depth: float) -> np.ndarray:
    """Pixels at least ``MIN_HEIGHT`` above the floor (all of them where none is)."""
    mask = floor_depth - depth >= MIN_HEIGHT
    return mask if mask.any() else np.ones_like(mask)


def spread_best(q: np.ndarray, count: int, spacing: float) -> np.ndarray:
    """Flat indices of up to ``count`` finite pixels of ``q``, best first, each at least ``spacing`` pixels from
    those before it."""
    flat = q.reshape(-1)
    order = np.argsort(-flat, kind="stable")
    order = order[np.isfinite(flat[order])]
    w = q.shape[1]
    chosen: list[int] = []
    for index in order:
        u, v = index % w, index // w
        if all((u - c % w) ** 2 + (v - c // w) ** 2 >= spacing ** 2 for c in chosen):
            chosen.append(int(index))
            if len(chosen) == count:
                break
    return np.array(chosen, dtype=np.int64)


def nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Each pixel the value of the nearest ``known`` pixel."""
    _, (rows, cols) = ndimage.distance_transform_edt(~known, return_indices=True)
    return values[rows, cols]


def load_equi(run: Path) -> tuple[EquiModel, dict]:
    """The model of a ``train equi`` run directory (or one of its ``grasps-*`` snapshots), in eval mode."""
    config = read_config(run)
    if config.get("architecture") != ARCHITECTURE:
        raise UserError(f"checkpoint {run} holds a {config.get('architecture')!r} model, not {ARCHITECTURE!r}")
    model = EquiModel(EquiNetConfig.from_json(config.get("net", {})))
    load_weights(run, model)
    return model.eval(), config


class EquiPlanner(Planner):
    """Greedy (``plan``): q1's best candidate pixel, q2's best angle there. While training, ``act`` draws the
    grasp instead: with probability epsilon a uniform candidate pixel and angle, else Boltzmann on q1 over the
    candidates, then on Q(phi) over a half-degree grid at the drawn pixel, both at temperature ``tau``."""

    name = "equi"

    def __init__(self, context: PlannerContext, model: EquiModel | None = None) -> None:
        self.camera = context.camera
        self.floor = float(context.camera.position[2])
        if model is None:
            checkpoint = context.checkpoint or shipped_checkpoint("equi")
            if checkpoint is None:
                raise UserError("the equi policy needs a checkpoint (a `hybridgrasp train equi` run directory)")
            model, _ = load_equi(checkpoint)
            model.export()
        self.model = model

    @torch.inference_mode()
    def values(self, depth: np.ndarray) -> np.ndarray:
        """q1's map (H, W), with non-candidate pixels at -inf."""
        q = self.model.pixel_values(preprocess(depth))[0].numpy().astype(np.float64)
        return np.where(candidates(depth, self.floor), q, -np.inf)

    @torch.inference_mode()
    def coefficients(self, depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> torch.Tensor:
        """The Fourier coefficients of Q(phi) at each pixel (u, v) of the image (q2's, or the joint map's)."""
        return self.model.coefficients_at(preprocess(depth), torch.as_tensor(u), torch.as_tensor(v))

    def best_angles(self, coefficients: torch.Tensor) -> torch.Tensor:
        """The greedy jaw angle of each crop's Q(phi): continuous, or the best of the K bins."""
        if not self.model.net.angle_bins:
            return best_angle(coefficients)[0]
        grid = self.model.net.angles()
        return grid[fourier_grid(coefficients, grid).argmax(dim=1)]

    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The position map (q1 rescaled to [0, 1] over the candidates, normalised: its best pixel is q1's) and
        the angle map (``ANGLE_MAP_PIXELS``)."""
        q = self.values(depth)
        finite = np.isfinite(q)
        low, high = q[finite].min(), q[finite].max()
        score = np.where(finite, (q - low) / (high - low) if high > low else 1.0, 0.0)
        w = depth.shape[1]
        order = spread_best(q, ANGLE_MAP_PIXELS, ANGLE_MAP_SPACING)
        phi = self.best_angles(self.coefficients(depth, order % w, order // w))
        known = np.zeros(depth.shape, bool)
        angles = np.zeros(depth.shape, np.float32)
        known.reshape(-1)[order] = True
        angles.reshape(-1)[order] = phi.numpy()
        return (score / score.sum()).astype(np.float32), nearest_fill(angles, known)

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        probability, angles = self.maps(depth)
        index = int(probability.reshape(-1).argmax())
        return GraspPlan(Grasp.from_index(index, float(angles.reshape(-1)[index]), depth.shape[1]),
                         probability, angles)

    def act(self, depth: np.ndarray, rng: np.random.Generator, epsilon: float, tau: float) -> GraspPlan:
        """A training grasp, drawn (the class docstring); its maps are q1's Boltzmann distribution and the greedy
        angle map."""
        depth = check_depth(depth, self.camera)
        q = self.values(depth)
        w = depth.shape[1]
        if rng.random() < epsilon:
            pool = np.flatnonzero(np.isfinite(q))
            index = int(pool[rng.integers(pool.size)])
            grasp = Grasp.from_index(index, float(rng.uniform(-math.pi / 2, math.pi / 2)), w)
            return GraspPlan(grasp, source="explore", sampled=True)
        index = int(rng.choice(q.size, p=boltzmann(q.reshape(-1), tau)))
        c = self.coefficients(depth, np.array([index % w]), np.array([index // w]))
        grid = self.model.net.angles()
        q_phi = fourier_grid(c, grid)[0].numpy().astype(np.float64)
        angle = float(grid[int(rng.choice(q_phi.size, p=boltzmann(q_phi, tau)))])
        probability = boltzmann(q.reshape(-1), tau).reshape(q.shape).astype(np.float32)
        return GraspPlan(Grasp.from_index(index, angle, w), probability, sampled=True)


def boltzmann(q: np.ndarray, tau: float) -> np.ndarray:
    """softmax(q / tau), with -inf entries at probability zero."""
    z = (q - q[np.isfinite(q)].max()) / tau
    p = np.exp(np.where(np.isfinite(z), z, -np.inf))
    return p / p.sum()


def model_config(model: EquiModel) -> dict:
    """What ``config.json`` records of the model."""
    return {"architecture": ARCHITECTURE, "net": asdict(model.net)}


@register("equi")
def _equi(context: PlannerContext) -> EquiPlanner:
    return EquiPlanner(context)


__all__ = ["EquiModel", "EquiNetConfig", "EquiPlanner", "boltzmann", "crops", "load_equi", "model_config"]
