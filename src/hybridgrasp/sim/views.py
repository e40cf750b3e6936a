"""Any calibrated depth camera, and its image turned into the one the planners were trained on.

A ``CameraModel`` is a pinhole camera (intrinsics, ROS CameraInfo's plumb_bob distortion) with its pose in the bin
frame (the world: origin at the bin floor's centre, z up). Its optical frame is ROS's and OpenCV's: x right, y
down, z forward along the optical axis. ``reproject`` turns its depth image into the top-down view of the training
camera (``Camera``): every pixel seen is lifted to the bin frame and projected down, the nearest surface kept
where several land on one pixel, NaN where nothing was seen. ``grasp_poses`` gives a planned grasp back as a pose
in the bin frame and in the camera's own frame. docs/own-camera.md has the conventions.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.sim.camera import Camera, CameraIntrinsics

OPENGL_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0])
"""OpenGL's camera axes (x right, y up, looking along -z) from the optical frame's (x right, y down, z forward)."""


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera: pinhole intrinsics, plumb_bob distortion (k1, k2, p1, p2, k3; empty: none) and the
    4 x 4 pose of its optical frame in the bin frame."""

    intrinsics: CameraIntrinsics
    pose: np.ndarray = field(repr=False)
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError(f"camera pose must be a finite 4 x 4 matrix, got shape {pose.shape}")
        rotation = pose[:3, :3]
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) or np.linalg.det(rotation) < 0:
            raise ValueError("camera pose's upper 3 x 3 must be a rotation (orthonormal, determinant 1)")
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "distortion", tuple(float(d) for d in self.distortion))

    @classmethod
    def looking_at(cls, intrinsics: CameraIntrinsics, eye, target, up=(0.0, 1.0, 0.0)) -> CameraModel:
        """The camera at ``eye`` looking at ``target`` with ``up`` (world) as near image-up as it can be."""
        eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
        forward = target - eye
        if np.linalg.norm(forward) < 1e-9:
            raise ValueError("camera eye and target must differ")
        z = forward / np.linalg.norm(forward)
        x = np.cross(z, -up)
        if np.linalg.norm(x) < 1e-9:  # looking along up: any right direction will do
            x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        pose[:3, 3] = eye
        return cls(intrinsics, pose)

    @classmethod
    def from_camera(cls, camera: Camera) -> CameraModel:
        """The simulator's top-down camera as a ``CameraModel``."""
        pose = np.eye(4)
        pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # +u along world +x, +v along world -y, looking down
        pose[:3, 3] = camera.position
        return cls(camera.intrinsics, pose)

    def view_matrix(self) -> list[float]:
        """OpenGL view matrix (column-major) of this camera, for rendering its view in PyBullet."""
        gl = np.eye(4)
        gl[:3, :3] = self.pose[:3, :3] @ OPENGL_FROM_OPTICAL
        gl[:3, 3] = self.pose[:3, 3]
        return np.linalg.inv(gl).T.reshape(-1).tolist()

    def camera_points(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points in the optical frame of the pixels with a depth (finite, > 0), and which pixels those are
        (a boolean image); distortion undone with OpenCV."""
        k = self.intrinsics
        valid = np.isfinite(depth) & (depth > 0)
        v, u = np.nonzero(valid)
        if self.distortion:
            import cv2

            matrix = np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])
            pixels = np.stack([u, v], axis=1).astype(np.float64)[:, None]
            xn, yn = cv2.undistortPoints(pixels, matrix, np.array(self.distortion))[:, 0].T
        else:
            xn, yn = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        z = depth[valid].astype(np.float64)
        return np.stack([xn * z, yn * z, z], axis=1), valid

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return points @ self.pose[:3, :3].T + self.pose[:3, 3]

    def from_world(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=np.float64) - self.pose[:3, 3]) @ self.pose[:3, :3]


def reproject(depth: np.ndarray, source: CameraModel, target: Camera) -> np.ndarray:
    """``source``'s depth image as ``target`` (the top-down training camera) would see it: float32 metres along
    ``target``'s optical axis, NaN where ``source`` saw nothing that lands there (the nearest surface where several
    land on one pixel). About 3 ms for a 640 x 480 image (``hybridgrasp bench sim`` with a view)."""
    k = source.intrinsics
    if depth.shape != (k.height, k.width):
        raise ValueError(f"depth image is {depth.shape[1]} x {depth.shape[0]}, but the camera is "
                         f"{k.width} x {k.height}")
    rays, offset = _rays_in(source, target)
    z = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, np.float32(0))
    q = rays * z + offset  # (3, H, W): each pixel's point in the target's optical frame
    t = target.intrinsics
    h, w = target.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        iu = np.rint(t.cx + t.fx * q[0] / q[2])
        iv = np.rint(t.cy + t.fy * q[1] / q[2])
    inside = valid & (q[2] > 0) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    nearest = np.full(h * w, np.inf, dtype=np.float32)
    np.minimum.at(nearest, (iv[inside] * w + iu[inside]).astype(np.intp), q[2][inside])
    return np.where(np.isfinite(nearest), nearest, np.nan).reshape(h, w)


_RAYS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _rays_in(source: CameraModel, target: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of ``source``, the direction (3, H, W; float32) of its unit-depth point in ``target``'s optical
    frame, and the offset of ``source``'s centre there: a point at depth z is ``rays * z + offset``. The lens
    is undone once per camera (OpenCV); the last few camera pairs are kept."""
    k = source.intrinsics
    key = (k, source.distortion, source.pose.tobytes(), target.intrinsics, tuple(target.position))
    if key not in _RAYS:
        v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
        if source.distortion:
            import cv2

            matrix = np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])
            pixels = np.stack([u.ravel(), v.ravel()], axis=1)[:, None]
            xn, yn = cv2.undistortPoints(pixels, matrix, np.array(source.distortion))[:, 0].T
            xn, yn = xn.reshape(u.shape), yn.reshape(u.shape)
        else:
            xn, yn = (u - k.cx) / k.fx, (v - k.cy) / k.fy
        flip = np.diag([1.0, -1.0, -1.0])  # the top-down camera's optical axes in the bin frame (its own inverse)
        rotation = flip @ source.pose[:3, :3]
        rays = np.einsum("ij,jhw->ihw", rotation, np.stack([xn, yn, np.ones_like(xn)]))
        offset = flip @ (source.pose[:3, 3] - np.asarray(target.position, dtype=np.float64))
        if len(_RAYS) >= 8:
            _RAYS.pop(next(iter(_RAYS)))
        _RAYS[key] = (rays.astype(np.float32), offset.astype(np.float32)[:, None, None])
    return _RAYS[key]


@dataclass(frozen=True)
class GraspPose:
    """A planned grasp as a pose: the point between the jaws' tips and the jaws' closing direction, in one frame."""

    position: tuple[float, float, float]
    """Metres."""
    rotation: tuple[tuple[float, float, float], ...]
    """3 x 3, columns: the closing direction (x), y = z × x, the approach direction (z: down into the bin)."""
    opening: float
    """Metres the jaws open to before closing."""

    def as_dict(self) -> dict:
        return {"position": list(self.position), "rotation": [list(r) for r in self.rotation],
                "opening": self.opening}


def grasp_poses(u: int, v: int, angle: float, depth: float, camera: Camera, source: CameraModel,
                opening: float) -> dict[str, GraspPose]:
    """A grasp planned at pixel (u, v) with jaw angle ``angle`` on ``camera``'s image whose depth there is
    ``depth``: its pose in the bin frame and in ``source``'s optical frame."""
    point = camera.pixel_to_world(u, v, depth)
    closing = np.array([math.cos(angle), -math.sin(angle), 0.0])  # the image's phi: from +u towards +v
    approach = np.array([0.0, 0.0, -1.0])
    rotation = np.stack([closing, np.cross(approach, closing), approach], axis=1)
    in_camera = source.pose[:3, :3].T @ rotation
    return {"bin": GraspPose(tuple(point.tolist()), tuple(map(tuple, rotation.tolist())), opening),
            "camera": GraspPose(tuple(source.from_world(point).tolist()), tuple(map(tuple, in_camera.tolist())),
                                opening)}


def load_camera(path: Path) -> CameraModel:
    """A camera from a JSON file with ROS CameraInfo's fields (``width``, ``height``, ``K`` row-major 3 x 3, ``D``,
    ``distortion_model`` plumb_bob) and ``pose``, the 4 x 4 pose of its optical frame in the bin frame (row-major);
    a missing or malformed field is a one-line error naming it."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise UserError(f"camera file {path}: {exc.strerror.lower() if exc.strerror else exc}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"camera file {path} is not valid JSON ({exc.msg}, line {exc.lineno})") from None
    def matrix(name: str, n: int) -> np.ndarray:
        values = np.asarray(data[name], dtype=np.float64)
        if values.size != n * n or not np.isfinite(values).all():
            raise ValueError(f"{name} must be {n * n} finite numbers (row-major {n} x {n}), got {values.size}")
        return values.reshape(n, n)

    if not isinstance(data, dict):
        raise UserError(f"camera file {path} is not a JSON object of CameraInfo's fields and a pose")
    try:
        k = matrix("K", 3)
        intrinsics = CameraIntrinsics(int(data["width"]), int(data["height"]), k[0, 0], k[1, 1], k[0, 2], k[1, 2])
        model = data.get("distortion_model", "plumb_bob") or "plumb_bob"
        if model != "plumb_bob":
            raise ValueError(f"distortion_model {model!r} is not plumb_bob")
        distortion = tuple(float(d) for d in data.get("D", ()) or ())
        if any(distortion) and len(distortion) not in (4, 5, 8):
            raise ValueError(f"D has {len(distortion)} coefficients (plumb_bob: 5)")
        return CameraModel(intrinsics, matrix("pose", 4), distortion if any(distortion) else ())
    except KeyError as exc:
        raise UserError(f"camera file {path} has no {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise UserError(f"camera file {path}: {str(exc).splitlines()[0]}") from None


def fill_holes(depth: np.ndarray, holes: np.ndarray | None = None) -> np.ndarray:
    """The image with its NaN pixels filled by OpenCV's inpainting (Telea 2004) from the pixels around them; the
    other pixels unchanged. (Inpainted as 16-bit over the image's own depth range: OpenCV 5.1's float32 inpainting
    returns values far outside its input's.)"""
    import cv2

    holes = np.isnan(depth) if holes is None else holes
    low, high = float(np.nanmin(depth)), float(np.nanmax(depth))
    span = high - low if high > low else 1.0
    scaled = np.where(holes, 0.0, (depth - low) / span * 65535.0).round().astype(np.uint16)
    filled = cv2.inpaint(scaled, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float64) / 65535.0 * span + low
    return np.where(holes, filled, depth).astype(np.float32)
