"""``hybridgrasp plan``: one grasp for a depth image from your own camera, by any planner.

The image (a 16-bit PNG in millimetres, or ``.npy`` in metres; 0 or NaN where nothing was seen) is reprojected
from the camera (``--camera FILE.json``: ROS CameraInfo's fields and the 4 x 4 pose of its optical frame in the
bin frame) into the top-down view the planners were trained on, its holes filled, and planned on; the grasp comes
back as JSON in the bin frame and in the camera's own frame, with a PNG of the image, the planner's map and the
grasp. docs/own-camera.md has the conventions.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tyro.conf import Positional

from hybridgrasp.config import Validated
from hybridgrasp.errors import UserError
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class PlanConfig(Validated):
    """Plan one grasp on a depth image from a calibrated camera; print it as JSON and draw it."""

    depth: Positional[Path]
    """The depth image: a 16-bit PNG in millimetres or a .npy array in metres (0 or NaN: nothing seen)."""
    camera: Path | None = None
    """The camera: a JSON file with CameraInfo's width, height, K, D (plumb_bob) and its 4 x 4 pose in the bin frame
    (default: the image is the simulator's own top-down view)."""
    policy: str = "equi"
    """The planner, NAME or NAME=RUN (a run directory, or a URL, pinned with #sha256=HEX); equi alone reads the
    shipped weights."""
    seed: int = 0
    """Seed of the planner's random stream (sampling planners)."""
    png: Path | None = None
    """Where to draw the image, the planner's map and the grasp (default: beside the depth image, .plan.png)."""
    json: bool = True
    """Print the grasp as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """The training camera and gripper the planner assumes."""


def read_depth(path: Path) -> np.ndarray:
    """Metres, float32, NaN where nothing was seen; a one-line error for anything else."""
    if not Path(path).is_file():
        raise UserError(f"depth image {path} does not exist")
    if Path(path).suffix.lower() == ".npy":
        try:
            depth = np.load(path, allow_pickle=False).astype(np.float32)
        except (ValueError, OSError) as exc:
            raise UserError(f"depth image {path} is not a numpy array file ({str(exc).splitlines()[0]})") from None
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2 or raw.dtype != np.uint16:
            raise UserError(f"depth image {path} is not a 16-bit single-channel PNG of millimetres")
        depth = raw.astype(np.float32) / 1000.0
    if depth.ndim != 2:
        raise UserError(f"depth image {path} has shape {depth.shape}, not H x W")
    if np.isinf(depth).any() or (depth < 0).any():
        raise UserError(f"depth image {path} holds negative or infinite depths")
    return np.where(depth > 0, depth, np.nan).astype(np.float32)


class GraspPlanner:
    """A planner loaded once for a camera, to plan on many of its images (``plan``); ``policy`` as ``--policy``,
    ``camera`` a ``sim.views.CameraModel`` (None: the simulator's top-down camera)."""

    def __init__(self, policy: str = "equi", camera=None, sim: SimConfig | None = None) -> None:
        from hybridgrasp.evaluate.stage import parse_method
        from hybridgrasp.policies.base import PlannerContext, make_planner
        from hybridgrasp.sim.views import CameraModel
        from hybridgrasp.sim.world import make_camera

        loading = time.perf_counter()
        self.sim = sim or SimConfig()
        self.top = make_camera(self.sim)
        self.camera = camera or CameraModel.from_camera(self.top)
        self.method = parse_method(policy)
        self.planner = make_planner(self.method.policy, PlannerContext(self.top, self.sim.gripper,
                                                                       self.method.checkpoint))
        self.load_seconds = time.perf_counter() - loading

    def plan(self, depth: np.ndarray, seed: int = 0) -> dict:
        """The grasp on ``depth`` (metres, NaN where nothing was seen): JSON-ready, with the top-down image and the
        plan for drawing under ``"_view"``."""
        from hybridgrasp.sim.views import fill_holes, grasp_poses, reproject

        start = time.perf_counter()
        view = reproject(depth, self.camera, self.top)
        holes = float(np.isnan(view).mean())
        if holes == 1.0:
            raise UserError("nothing the camera saw falls in the planners' view of the bin (check its pose)")
        plan = self.planner.plan(view, np.random.default_rng(seed))
        filled = fill_holes(view) if holes else view
        g, gripper = plan.grasp, self.sim.gripper
        poses = grasp_poses(g.u, g.v, g.angle, float(filled[g.v, g.u]), self.top, self.camera, gripper.max_opening)
        score = None if plan.position_probability is None else float(plan.position_probability[g.v, g.u])
        checkpoint = self.method.checkpoint
        return {"planner": self.method.policy, "checkpoint": str(checkpoint) if checkpoint else None,
                "pixel": {"u": g.u, "v": g.v}, "angle": g.angle, "score": score, "holes": holes,
                "bin": poses["bin"].as_dict(), "camera": poses["camera"].as_dict(),
                "seconds": time.perf_counter() - start, "load_seconds": self.load_seconds,
                "_view": (filled, plan, self.top, gripper)}


def plan_grasp(depth: np.ndarray, camera=None, policy: str = "equi", sim: SimConfig | None = None,
               seed: int = 0) -> dict:
    """One grasp on one image: ``GraspPlanner(policy, camera, sim).plan(depth, seed)`` (for many images, keep the
    ``GraspPlanner``: loading is most of the time)."""
    return GraspPlanner(policy, camera, sim).plan(depth, seed)


def draw(view: np.ndarray, plan, camera, gripper, path: Path) -> None:
    """The top-down image, the planner's map over it and the grasp's jaw line."""
    from hybridgrasp.viz.png import _matplotlib

    plt = _matplotlib()
    fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    axes[0].imshow(view, cmap="gray_r")
    axes[0].set_title("depth, as the planner saw it")
    if plan.position_probability is not None:
        axes[1].imshow(view, cmap="gray_r")
        axes[1].imshow(plan.position_probability, cmap="magma", alpha=0.6)
        axes[1].set_title("the planner's map")
    g = plan.grasp
    half = gripper.max_opening / 2 / camera.metres_per_pixel(float(view[g.v, g.u]))
    du, dv = half * np.cos(g.angle), half * np.sin(g.angle)
    for ax in axes:
        ax.plot([g.u - du, g.u + du], [g.v - dv, g.v + dv], color="cyan", linewidth=2)
        ax.plot(g.u, g.v, "o", color="cyan", markersize=4)
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: PlanConfig) -> tuple[dict, str]:
    from hybridgrasp.sim.views import load_camera

    depth = read_depth(cfg.depth)
    camera = load_camera(cfg.camera) if cfg.camera is not None else None
    result = plan_grasp(depth, camera, cfg.policy, cfg.sim, cfg.seed)
    view, plan, top, gripper = result.pop("_view")
    png = cfg.png or cfg.depth.with_suffix(".plan.png")
    draw(view, plan, top, gripper, png)
    result["png"] = str(png)
    if not cfg.json:
        b = result["bin"]["position"]
        return result, (f"plan: {result['planner']} grasps at pixel ({result['pixel']['u']}, {result['pixel']['v']}),"
                        f" jaw angle {result['angle']:.3f} rad; in the bin frame ({b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f})"
                        f" m -> {png}")
    return result, json.dumps(result)
