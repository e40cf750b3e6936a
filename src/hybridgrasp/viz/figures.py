"""The content of a replayed step as arrays: colormapped maps and the jaw drawing (shared by Rerun and PNG)."""

from __future__ import annotations

import math

import numpy as np

from hybridgrasp.sim.grasp import Grasp
from hybridgrasp.sim.jaws import jaw_pixels, jaw_segments


def parse_selection(selection: str | None, available: list[int]) -> list[int]:
    """Episodes named by "3", "0-9" or "0-4,8,10-12" (inclusive ranges); all when None."""
    if selection is None:
        return list(available)
    chosen: set[int] = set()
    for part in selection.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                chosen.update(range(lo, hi + 1))
            elif part:
                chosen.add(int(part))
        except ValueError:
            raise ValueError(f"episodes selection {selection!r} is not like 0-9,12") from None
    return [e for e in available if e in chosen]


def colormap(values: np.ndarray, name: str = "viridis", lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """float map -> (H, W, 3) uint8 through a matplotlib colormap."""
    import matplotlib

    v = values.astype(np.float64)
    lo = float(np.nanmin(v)) if lo is None else lo
    hi = float(np.nanmax(v)) if hi is None else hi
    scaled = (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)
    return (matplotlib.colormaps[name](np.clip(scaled, 0, 1))[..., :3] * 255).astype(np.uint8)


def jaw_strips(grasp: Grasp, half_open_px: float, pad_px: float) -> list[np.ndarray]:
    """Line strips (pixel-centre coordinates + 0.5, as Rerun and Foxglove put pixel corners at integers):
    the two jaw pads and the closing line between them."""
    p = np.array(jaw_segments(grasp, half_open_px, pad_px)) + 0.5
    return [p[0:2], p[2:4], np.stack([(p[0] + p[1]) / 2, (p[2] + p[3]) / 2])]


def jaw_sizes(env: dict) -> tuple[float, float]:
    """Half opening and half pad width in pixels at the table, from an episode's logged simulator config."""
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera

    config = sim_config_from_dict(env)
    return jaw_pixels(make_camera(config), config.gripper)


def angle_colors(angle: np.ndarray) -> np.ndarray:
    """Jaw angles in [-pi/2, pi/2] on a cyclic colormap (phi and phi + pi are the same jaw line)."""
    return colormap(angle, "twilight", -math.pi / 2, math.pi / 2)
