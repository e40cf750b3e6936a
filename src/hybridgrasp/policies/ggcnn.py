"""GGCNN (Morrison et al. 2018), the paper's supervised baseline (section 5.2), and its planner.

The network maps a depth image to four maps at the input's size: grasp quality, cos 2phi, sin 2phi and
gripper width. The planner grasps at the best pixel of the quality map (or samples from it) with the angle
0.5 * atan2(sin, cos) there; its quality map is the position-probability map the logs and viz show.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import GraspPlan, Planner, PlannerContext, check_depth, normalise, register
from hybridgrasp.policies.nets import load_model, preprocess
from hybridgrasp.sim.grasp import Grasp, wrap_angle

ARCHITECTURE = "ggcnn"
QUALITY_SIGMA = 1.0


def conv(cin: int, cout: int, k: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=dilation * (k // 2), dilation=dilation), nn.ReLU(inplace=True))


class GGCNN(nn.Module):
    """Four convolutional and two dilated convolutional layers (GG-CNN2 layout), then upsampling to the input
    size; four 1x1 heads give quality, cos 2phi, sin 2phi and width."""

    def __init__(self, channels: int = 16) -> None:
        super().__init__()
        c = channels
        self.features = nn.Sequential(
            conv(1, c, 11), conv(c, c, 5), nn.MaxPool2d(2),
            conv(c, c, 5), conv(c, c, 5), nn.MaxPool2d(2),
            conv(c, 2 * c, 5, dilation=2), conv(2 * c, 2 * c, 5, dilation=4),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False), conv(2 * c, c, 3),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False), conv(c, c, 3),
        )
        self.heads = nn.Conv2d(c, 4, 1)
        # `bench model --network ggcnn --batch 32`: channels-last 1.6x NCHW for training, 1.7x for inference
        self.memory_format = torch.channels_last
        self.to(memory_format=self.memory_format)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) normalised depth -> (N, 4, H, W): quality, cos 2phi, sin 2phi, width."""
        h, w = depth.shape[-2:]
        out = self.heads(self.features(depth.contiguous(memory_format=self.memory_format)))
        if out.shape[-2:] != (h, w):
            out = nn.functional.interpolate(out, size=(h, w), mode="bilinear", align_corners=False)
        return out


def load_ggcnn(run: Path) -> tuple[GGCNN, dict]:
    """The trained network of a ``train ggcnn`` run directory, in eval mode."""
    return load_model(run, ARCHITECTURE, lambda c: GGCNN(channels=int(c.get("channels", 16))))


def angle_from_maps(cos2: np.ndarray, sin2: np.ndarray) -> np.ndarray:
    """Jaw angle phi in [-pi/2, pi/2) from the cos 2phi and sin 2phi maps."""
    return wrap_angle(0.5 * np.arctan2(sin2, cos2)).astype(np.float32)


class GGCNNPlanner(Planner):
    """Best (or sampled) pixel of the quality map, angle from the cos/sin maps there."""

    name = "ggcnn"

    def __init__(self, context: PlannerContext) -> None:
        if context.checkpoint is None:
            raise UserError("the ggcnn policy needs a checkpoint (a `hybridgrasp train ggcnn` run directory)")
        self.camera = context.camera
        self.model, self.config = load_ggcnn(context.checkpoint)
        self.sample = context.sample

    @torch.inference_mode()
    def _outputs(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The smoothed quality map and the angle map."""
        out = self.model(preprocess(depth))[0].numpy()
        # Morrison et al. smooth the quality map with a Gaussian (sigma 2 px on their 300 px maps) before the
        # argmax; the same physical size on our 128 px image is sigma = 1 px.
        quality = cv2.GaussianBlur(np.clip(out[0], 0.0, None), (0, 0), QUALITY_SIGMA)
        return quality, angle_from_maps(out[1], out[2])

    def maps(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        quality, angles = self._outputs(depth)
        return normalise(quality), angles

    def score(self, depth: np.ndarray) -> np.ndarray:
        """The planner's own value of the grasp at each pixel, comparable across images: the smoothed quality."""
        return self._outputs(depth)[0]

    def plan(self, depth, rng, *, segmentation=None) -> GraspPlan:
        depth = check_depth(depth, self.camera)
        probability, angles = self.maps(depth)
        flat = probability.reshape(-1)
        index = int(rng.choice(flat.size, p=flat / flat.sum())) if self.sample else int(flat.argmax())
        grasp = Grasp.from_index(index, float(angles.reshape(-1)[index]), depth.shape[1])
        return GraspPlan(grasp, probability, angles, sampled=self.sample)


@register("ggcnn")
def _ggcnn(context: PlannerContext) -> GGCNNPlanner:
    return GGCNNPlanner(context)


__all__ = ["GGCNN", "GGCNNPlanner", "angle_from_maps", "load_ggcnn", "preprocess"]
