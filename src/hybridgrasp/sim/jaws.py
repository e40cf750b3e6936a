"""The gripper's jaws in the image: their drawn outline and the footprint a grasp label covers."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hybridgrasp.sim.camera import Camera
from hybridgrasp.sim.config import GripperConfig
from hybridgrasp.sim.grasp import Grasp


def jaw_pixels(camera: Camera, gripper: GripperConfig) -> tuple[float, float]:
    """Half the jaw opening and half the pad width, in pixels at the table (the camera's height)."""
    mpp = camera.metres_per_pixel(camera.position[2])
    return gripper.max_opening / 2 / mpp, gripper.finger_width / 2 / mpp


def jaw_segments(grasp: Grasp, half_open_px: float, pad_px: float) -> list[tuple[float, float]]:
    """End points (u, v) of the two jaw pads, each drawn across the closing line at +-half_open_px."""
    c, s = math.cos(grasp.angle), math.sin(grasp.angle)
    points = []
    for side in (-1.0, 1.0):
        cu, cv = grasp.u + side * half_open_px * c, grasp.v + side * half_open_px * s
        points += [(cu - pad_px * s, cv + pad_px * c), (cu + pad_px * s, cv - pad_px * c)]
    return points


@dataclass(frozen=True)
class Footprint:
    """The jaw footprint a grasp label covers, in pixels: GGCNN's target rectangle, and the pixels H-PG's
    ``--angle-target footprint`` reads the angle over."""

    length: float
    """Along the jaws' closing line: the centre part of the jaw span (a third by default, as in Morrison et
    al.'s code, which draws the centre third of each grasp rectangle)."""
    width: float
    """Across it: the pad width."""

    @classmethod
    def of_jaws(cls, camera: Camera, gripper: GripperConfig, depth: float, fraction: float = 1 / 3) -> Footprint:
        """The footprint of the gripper's jaws seen at `depth` metres: `fraction` of the full jaw span long
        (Morrison et al.: the centre third), the pad width across (~7 x 6 px at 128 px)."""
        mpp = camera.metres_per_pixel(depth)
        return cls(gripper.max_opening * fraction / mpp, gripper.finger_width / mpp)

    def mask(self, shape: tuple[int, int], u: int, v: int, angle: float) -> np.ndarray:
        """The footprint of a grasp as a 0/1 uint8 image: a rectangle centred on (u, v), its length along the
        closing line phi; the grasp pixel itself always on."""
        c, s = math.cos(angle), math.sin(angle)
        half_l, half_w = self.length / 2, self.width / 2
        corners = np.array([[u + dx * c - dy * s, v + dx * s + dy * c]
                            for dx, dy in ((-half_l, -half_w), (half_l, -half_w), (half_l, half_w),
                                           (-half_l, half_w))])
        mask = np.zeros(shape, np.uint8)
        cv2.fillPoly(mask, [np.round(corners * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
        mask[v, u] = 1
        return mask
