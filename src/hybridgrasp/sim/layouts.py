"""Where objects start in the bin: one at a random pose (``single``), a heap (``pile``), or upright side by
side (``packed``): the scenes of the clutter-removal benchmarks (VGN, Breyer et al. 2020; GIGA, Jiang et al.
2021). Each is a function of the episode's generator alone, so a seed fixes the whole scene."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from hybridgrasp.sim.config import SceneConfig

PILE_SPREAD = 0.03
"""Standard deviation of the objects' drop points around the pile's centre, in metres."""
PILE_LAYER = 0.06
"""Height between successive drops of a pile, in metres."""
PACKED_GAP = 0.02
"""Least clearance between two packed objects' footprint circles, in metres."""
PACKED_TRIES = 50
"""Placements tried for each packed object before it is left out (and counted)."""


def _quaternion(rotation: np.ndarray) -> list[float]:
    """A rotation matrix as PyBullet's (x, y, z, w) quaternion."""
    m = rotation
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return [x, y, z, w]


def _yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pile_positions(scene: SceneConfig, count: int, rng: np.random.Generator) -> list[list[float]]:
    """Drop points of a heap: around one centre in the grasp area, each higher than the last."""
    half = scene.grasp_half_extent
    centre = rng.uniform(-half * 0.6, half * 0.6, size=2)
    points = np.clip(centre + rng.normal(0.0, PILE_SPREAD, size=(count, 2)), -half, half)
    return [[float(x), float(y), scene.drop_height + PILE_LAYER * k] for k, (x, y) in enumerate(points)]


@lru_cache(maxsize=256)
def _upright(urdf: Path) -> tuple[np.ndarray, float, float]:
    """The rotation that stands the object on its most stable face, its footprint radius and its lowest
    point's height below the link frame once turned so."""
    from hybridgrasp.sim.extent import collision_points, resting_face, upright

    points, com = collision_points(urdf)
    rotation = upright(resting_face(points, com))
    turned = points @ rotation.T
    radius = float(np.max(np.hypot(turned[:, 0], turned[:, 1])))
    return rotation, radius, float(-turned[:, 2].min())


def packed_poses(scene: SceneConfig, urdfs: list[Path], rng: np.random.Generator) -> list[tuple | None]:
    """Upright poses at random yaw, footprints a gap apart within the grasp area; None for an object that did
    not fit in PACKED_TRIES tries."""
    half, placed, out = scene.grasp_half_extent, [], []
    for urdf in urdfs:
        rotation, radius, below = _upright(Path(urdf))
        yaw = float(rng.uniform(-math.pi, math.pi))
        pose = None
        for _ in range(PACKED_TRIES):
            xy = rng.uniform(-half, half, size=2)
            if all(math.dist(xy, q) >= radius + r + PACKED_GAP for q, r in placed):
                placed.append((xy, radius))
                pose = ([float(xy[0]), float(xy[1]), below + 0.002], _quaternion(_yaw(yaw) @ rotation))
                break
        out.append(pose)
    return out
