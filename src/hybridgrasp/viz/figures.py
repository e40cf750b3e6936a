"""The content of a replayed step as arrays: colormapped maps and the jaw drawing (shared by Rerun and PNG)."""

from __future__ import annotations

import json
import math
from functools import lru_cache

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


@lru_cache(maxsize=16)
def _logged_sim(text: str):
    """An episode's logged simulator config (its JSON text) and its camera, built once for every step."""
    from hybridgrasp.sim.config import sim_config_from_dict
    from hybridgrasp.sim.world import make_camera

    config = sim_config_from_dict(json.loads(text))
    return config, make_camera(config)


def logged_sim(env: dict):
    return _logged_sim(json.dumps(env, sort_keys=True))


def jaw_sizes(env: dict) -> tuple[float, float]:
    """Half opening and half pad width in pixels at the table, from an episode's logged simulator config."""
    config, camera = logged_sim(env)
    return jaw_pixels(camera, config.gripper)


def depth_range(depth: np.ndarray, env: dict | None = None) -> tuple[float, float]:
    """The colour range of a depth image: from the top of the tallest object in the grasp area to the bin
    floor, so that objects, not the floor, span the colour map. ``env`` (an episode's logged simulator
    config) gives the floor and the grasp area exactly; without it the floor is the image's median (the
    floor fills most of a bin image) and the area its central half."""
    h, w = depth.shape
    if env:
        config, camera = logged_sim(env)
        floor = float(config.scene.camera_height)
        half = int(config.scene.grasp_half_extent / camera.metres_per_pixel(floor))
    else:
        floor, half = float(np.median(depth)), min(h, w) // 4
    v, u = h // 2, w // 2
    area = depth[max(0, v - half): v + half + 1, max(0, u - half): u + half + 1]
    top = float(np.min(area)) if area.size else floor
    return min(top, floor - 0.01), floor  # at least a centimetre, so an empty bin is not one colour


def angle_colors(angle: np.ndarray) -> np.ndarray:
    """Jaw angles in [-pi/2, pi/2] on a cyclic colormap (phi and phi + pi are the same jaw line)."""
    return colormap(angle, "twilight", -math.pi / 2, math.pi / 2)
