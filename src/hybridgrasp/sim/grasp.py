"""Planar grasps g = (u, v, phi) (paper section 3) and the outcome of executing one."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

ANGLE_LOW, ANGLE_HIGH = -math.pi / 2, math.pi / 2


class Failure(str, Enum):
    """Why a grasp failed."""

    MISSED = "missed"
    """The jaws closed on nothing."""
    SLIPPED = "slipped"
    """The jaws touched an object but it did not stay up through the hold."""
    COLLIDED = "collided"
    """The descent was stopped by the bin or the table before the grasp depth."""
    UNREACHABLE = "unreachable"
    """The robot could not reach the grasp pose."""


@dataclass(frozen=True)
class Grasp:
    """A planar grasp in image coordinates: pixel column u, row v, and jaw angle phi in [-pi/2, pi/2]."""

    u: int
    v: int
    angle: float

    def __post_init__(self) -> None:
        for name in ("u", "v"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"grasp {name} must be an integer pixel coordinate, got {value!r}")
        if not isinstance(self.angle, (int, float, np.floating)) or not math.isfinite(self.angle):
            raise ValueError(f"grasp angle must be a finite number in [-pi/2, pi/2], got {self.angle!r}")
        if not ANGLE_LOW - 1e-6 <= self.angle <= ANGLE_HIGH + 1e-6:  # float32 rounding of +-pi/2 is allowed
            raise ValueError(f"grasp angle must be in [-pi/2, pi/2], got {self.angle}")
        object.__setattr__(self, "angle", float(min(max(self.angle, ANGLE_LOW), ANGLE_HIGH)))

    def check_inside(self, shape: tuple[int, int]) -> None:
        """Raise ValueError unless the pixel lies inside an image of ``shape`` (H, W)."""
        h, w = shape
        if not 0 <= self.u < w:
            raise ValueError(f"grasp u must be in [0, {w - 1}], got {self.u}")
        if not 0 <= self.v < h:
            raise ValueError(f"grasp v must be in [0, {h - 1}], got {self.v}")

    def index(self, width: int) -> int:
        """Row-major flat pixel index v * W + u (the env's ``position`` action)."""
        return int(self.v) * width + int(self.u)

    @classmethod
    def from_index(cls, index: int, angle: float, width: int) -> Grasp:
        return cls(u=int(index) % width, v=int(index) // width, angle=float(angle))


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """The same jaw line with its angle brought into [-pi/2, pi/2)."""
    return (np.asarray(angle) + math.pi / 2) % math.pi - math.pi / 2


@dataclass(frozen=True)
class Tried:
    """A grasp a look-ahead planner tried in the simulator (``GraspEnv.probe``) before it chose, and whether it
    lifted an object."""

    grasp: Grasp
    success: bool


@dataclass(frozen=True)
class GraspOutcome:
    """What happened when a grasp was executed."""

    success: bool
    failure: Failure | None
    position: tuple[float, float, float]
    """World position of the tool centre point at the bottom of the descent."""
    yaw: float
    """Gripper yaw about world +z, in radians."""
    object_name: str | None
    """The object lifted (success) or touched (failure), when there was one."""
    contact_height: float | None = None
    """Height at which the guarded descent stopped on contact, if it did."""

    @property
    def reward(self) -> float:
        return 1.0 if self.success else 0.0
