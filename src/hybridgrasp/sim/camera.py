"""The top-down depth camera: one value object that every pixel <-> world conversion goes through.

Conventions (used by every planner, the logs and the docs):

- The camera sits at ``position`` and looks straight down; the camera frame has x along +u (image right),
  y along +v (image down) and z along the optical axis, into the scene.
- In the world, +u runs along world +x and +v along world -y, so an image shows the bin as seen from above
  with world +y at the top.
- Pixel (u, v) is column u, row v; its centre is at integer coordinates. The flat index is v * W + u.
- A grasp angle phi is the direction of the jaws' closing line in the image, measured from +u towards +v
  (a right-handed turn about the camera's z axis). In the world the jaw line has yaw -phi about +z.
  Jaws are symmetric, so phi and phi + pi are the same grasp: phi lives in [-pi/2, pi/2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, with pixel centres at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> CameraIntrinsics:
        """Intrinsics of PyBullet's symmetric OpenGL camera with vertical field of view ``fov_deg``.

        The principal point is where PyBullet's TinyRenderer really puts it: it samples pixel (u, v) at
        (u - 0.5, v + 0.5) of the ideal pixel-centre grid, so the optical axis falls on (W/2, H/2 - 1), not on
        the geometric centre ((W-1)/2, (H-1)/2). Measured by tests/sim/test_camera.py.
        """
        fy = height / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
        return cls(width=width, height=height, fx=fy, fy=fy, cx=width / 2.0, cy=height / 2.0 - 1.0)


@dataclass(frozen=True)
class Camera:
    """Intrinsics plus the pose of the downward-looking camera, and its clipping planes."""

    intrinsics: CameraIntrinsics
    position: tuple[float, float, float]
    near: float
    far: float

    @property
    def shape(self) -> tuple[int, int]:
        return (self.intrinsics.height, self.intrinsics.width)

    def pixel_to_world(self, u: float | np.ndarray, v: float | np.ndarray, depth: float | np.ndarray) -> np.ndarray:
        """World point(s) seen at pixel (u, v) with metric depth (distance along the optical axis)."""
        k = self.intrinsics
        depth = np.asarray(depth, dtype=np.float64)
        xc = (np.asarray(u, dtype=np.float64) - k.cx) * depth / k.fx
        yc = (np.asarray(v, dtype=np.float64) - k.cy) * depth / k.fy
        px, py, pz = self.position
        return np.stack([px + xc, py - yc, pz - depth], axis=-1)

    def world_to_pixel(self, point: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) and depth of world point(s) with shape (..., 3)."""
        k = self.intrinsics
        point = np.asarray(point, dtype=np.float64)
        px, py, pz = self.position
        xc, yc, depth = point[..., 0] - px, py - point[..., 1], pz - point[..., 2]
        return k.cx + k.fx * xc / depth, k.cy + k.fy * yc / depth, depth

    def metres_per_pixel(self, depth: float) -> float:
        """Size of one pixel at ``depth`` metres, in metres."""
        return depth / self.intrinsics.fx

    def linearize(self, zbuffer: np.ndarray) -> np.ndarray:
        """Metric depth (float32 metres along the optical axis) from an OpenGL z-buffer in [0, 1]."""
        z = np.asarray(zbuffer, dtype=np.float64)
        return (self.far * self.near / (self.far - (self.far - self.near) * z)).astype(np.float32)

    def view_matrix(self) -> list[float]:
        """OpenGL view matrix (column-major) looking straight down with world +y up in the image."""
        px, py, pz = self.position
        eye, target, up = np.array([px, py, pz]), np.array([px, py, 0.0]), np.array([0.0, 1.0, 0.0])
        f = (target - eye) / np.linalg.norm(target - eye)
        s = np.cross(f, up)
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = s, u, -f
        m[:3, 3] = -m[:3, :3] @ eye
        return m.T.reshape(-1).tolist()

    def projection_matrix(self) -> list[float]:
        """OpenGL projection matrix (column-major) matching the intrinsics."""
        k = self.intrinsics
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0] = 2 * k.fx / k.width
        m[1, 1] = 2 * k.fy / k.height
        m[0, 2] = 1 - 2 * k.cx / k.width  # zero for the renderer's own principal point (see from_fov)
        m[1, 2] = 2 * (k.cy + 1) / k.height - 1
        m[2, 2] = -(f + n) / (f - n)
        m[2, 3] = -2 * f * n / (f - n)
        m[3, 2] = -1.0
        return m.T.reshape(-1).tolist()


def jaw_direction_world(angle: float) -> np.ndarray:
    """Unit vector (x, y) of the jaws' closing line in the world for image angle phi."""
    return np.array([math.cos(angle), -math.sin(angle)])


def world_yaw(angle: float) -> float:
    """Gripper yaw about world +z that puts its jaw line at image angle phi."""
    return -angle
