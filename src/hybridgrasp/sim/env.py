"""``GraspEnv``: the paper's bin-grasping MDP (section 3) as a Gymnasium environment.

Observation: the depth image (H, W) float32 metres. Action: ``Dict(position=Discrete(H*W),
angle=Box(-pi/2, pi/2, (1,)))`` with position = v * W + u (row-major); see ``hybridgrasp.sim.camera``
for which way u, v and phi run. Single-object episodes end after each grasp; multi-object episodes remove
a grasped object and end when the bin is empty (terminated) or after ``max_steps`` grasps (truncated); a
pile or packed round also ends after ``max_failures`` consecutive failures, and an object knocked out of the
bin is taken out and counted as lost.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hybridgrasp.sim.config import SimConfig
from hybridgrasp.sim.grasp import Grasp, GraspOutcome
from hybridgrasp.sim.objects import ObjectSet, load_object_set
from hybridgrasp.sim.views import fill_holes
from hybridgrasp.sim.world import BinWorld, Frame


def action_to_grasp(action: Any, width: int, height: int) -> Grasp:
    """Validate a Dict action and turn it into a Grasp; ValueError names the bad field."""
    if not isinstance(action, dict) or set(action) != {"position", "angle"}:
        raise ValueError("action must be a dict with keys 'position' and 'angle'")
    position, angle = action["position"], np.asarray(action["angle"])
    if isinstance(position, (bool, np.bool_)) or not isinstance(position, (int, np.integer)) and not (
            isinstance(position, np.ndarray) and position.shape == () and np.issubdtype(position.dtype, np.integer)):
        raise ValueError(f"action position must be an integer pixel index, got {position!r}")
    position = int(position)
    if not 0 <= position < width * height:
        raise ValueError(f"action position must be in [0, {width * height - 1}], got {position}")
    if angle.shape not in ((), (1,)) or not np.issubdtype(angle.dtype, np.floating):
        raise ValueError(f"action angle must be a float array of shape (1,), got shape {angle.shape} "
                         f"and dtype {angle.dtype}")
    value = float(angle.reshape(-1)[0])
    if not math.isfinite(value) or not -math.pi / 2 - 1e-6 <= value <= math.pi / 2 + 1e-6:
        raise ValueError(f"action angle must be finite and in [-pi/2, pi/2], got {value}")
    return Grasp.from_index(position, float(np.clip(value, -math.pi / 2, math.pi / 2)), width)


class GraspEnv(gym.Env):
    """Bin grasping from one top-down depth image with the hybrid (pixel, angle) action."""

    metadata = {"render_modes": ["depth_array"], "render_fps": 4}

    def __init__(self, objects: str | Path | ObjectSet = "builtin", config: SimConfig | None = None,
                 render_mode: str | None = None, robot: str | None = None,
                 robot_dir: str | Path | None = None) -> None:
        """``robot`` ('floating' or 'lrmate200id') and ``robot_dir`` override those fields of ``config``."""
        config = config or SimConfig()
        if robot is not None or robot_dir is not None:
            config = replace(config, robot=robot or config.robot,
                             robot_dir=Path(robot_dir) if robot_dir is not None else config.robot_dir)
        self.config = config
        self.object_set = objects if isinstance(objects, ObjectSet) else load_object_set(objects)
        self.world = BinWorld(self.config, self.object_set)
        self.camera = self.world.camera
        h, w = self.camera.shape
        self.observation_space = spaces.Box(0.0, float(self.camera.far), shape=(h, w), dtype=np.float32)
        self.action_space = spaces.Dict({
            "position": spaces.Discrete(h * w),
            "angle": spaces.Box(-math.pi / 2, math.pi / 2, shape=(1,), dtype=np.float32),
        })
        self.render_mode = render_mode
        self.frame: Frame | None = None
        self.steps = self.failures = 0
        self.cleared: list[str] = []
        self.lost: list[str] = []
        self.episode_objects: tuple[str, ...] = ()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        names = options.get("objects")
        if names is None:
            picks = self.np_random.integers(len(self.object_set.objects), size=self.config.scene.num_objects)
            names = tuple(self.object_set.names[int(i)] for i in picks)
        self.episode_objects = tuple(names)
        self.world.reset(self.np_random, self.episode_objects)
        self.steps, self.failures = 0, 0
        self.cleared, self.lost = [], list(self.world.fell_out)
        self.frame = self.world.render(self.np_random)
        return self.frame.depth.copy(), self._info()

    def _info(self) -> dict[str, Any]:
        """``objects`` in the bin now; for a round, ``cleared`` (taken by successful grasps), ``lost`` (out of
        the bin, taken out), ``left_out`` (packed objects that found no room) and ``outside`` (at the start,
        at rest in the bin but outside the grasp area: still in play)."""
        return {"objects": tuple(self.world.names), "segmentation": self.frame.segmentation.copy(),
                "settle_time": self.world.settle_time, "cleared": tuple(self.cleared), "lost": tuple(self.lost),
                "left_out": tuple(self.world.left_out), "outside": tuple(self.world.outside)}

    def step(self, action):
        if self.frame is None:
            raise RuntimeError("call reset() before step()")
        h, w = self.camera.shape
        grasp = action_to_grasp(action, w, h)
        seen = self.frame.depth
        outcome = self.world.execute(grasp, fill_holes(seen) if np.isnan(seen).any() else seen)  # as planners read it
        self.steps += 1
        scene = self.config.scene
        if outcome.success and scene.num_objects > 1:
            self.world.remove(self.world.names.index(outcome.object_name))
            self.cleared.append(outcome.object_name)
        if scene.layout != "single":  # what the attempt disturbed (a slipped object, a nudged pile) comes to rest
            self.world.settle()  # before the next image is taken
        self.lost += self.world.remove_lost()  # knocked out of the bin: removed, not cleared (clutter layouts)
        self.failures = 0 if outcome.success else self.failures + 1
        single = scene.num_objects == 1
        terminated = single or not self.world.names
        gave_up = scene.layout != "single" and self.failures >= scene.max_failures
        truncated = not terminated and (self.steps >= scene.max_steps or gave_up)
        self.frame = self.world.render(self.np_random)
        info = self._info() | {
            "success": outcome.success,
            "failure": outcome.failure.value if outcome.failure else None,
            "grasp": grasp,
            "grasp_world": {"x": outcome.position[0], "y": outcome.position[1], "z": outcome.position[2],
                            "yaw": outcome.yaw},
            "object": outcome.object_name,
            "episode_objects": self.episode_objects,
        }
        return self.frame.depth.copy(), outcome.reward, terminated, truncated, info

    def probe(self, grasp: Grasp) -> GraspOutcome:
        """What ``step`` would give for ``grasp`` on the current image, with the bin put back as it was: the
        simulator's look-ahead, for privileged planners (``search``) only."""
        if self.frame is None:
            raise RuntimeError("call reset() before probe()")
        return self.world.probe(grasp, self.frame.depth)

    def render(self):
        return None if self.frame is None else self.frame.depth.copy()

    def close(self) -> None:
        self.world.close()
