"""An object's size as it lies in the bin: the extent of its collision geometry in its most stable resting
pose (the face of the convex hull it settles on that keeps the centre of mass lowest)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    return np.array([float(x) for x in text.split()] if text else default, dtype=np.float64)


def _rotation(rpy: np.ndarray) -> np.ndarray:
    """URDF's fixed-axis roll, pitch, yaw as a rotation matrix (Rz @ Ry @ Rx)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _obj_vertices(path: Path) -> np.ndarray:
    try:
        rows = [line.split()[1:4] for line in path.read_text(errors="replace").splitlines() if line.startswith("v ")]
    except OSError as exc:
        raise UserError(f"cannot read mesh {path}: {exc}") from None
    if not rows:
        raise UserError(f"mesh {path} has no vertices (only Wavefront .obj meshes are measured)")
    return np.array(rows, dtype=np.float64)


def _sphere(radius: float, n: int = 400) -> np.ndarray:
    """Points spread evenly over a sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z, theta = 1 - 2 * k / n, math.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z ** 2)
    return radius * np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)


def _shape_points(geometry: ET.Element, folder: Path) -> np.ndarray:
    """Points whose convex hull is the geometry's, in the geometry's own frame."""
    mesh, box = geometry.find("mesh"), geometry.find("box")
    sphere, cylinder = geometry.find("sphere"), geometry.find("cylinder")
    if mesh is not None:
        return _obj_vertices(folder / mesh.get("filename", "")) * _floats(mesh.get("scale"), (1.0, 1.0, 1.0))
    if box is not None:
        half = _floats(box.get("size"), (0.0, 0.0, 0.0)) / 2
        return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    if sphere is not None:
        return _sphere(float(sphere.get("radius", 0)))
    if cylinder is not None:
        radius, length = float(cylinder.get("radius", 0)), float(cylinder.get("length", 0))
        a = np.linspace(0, 2 * math.pi, 128, endpoint=False)
        ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
        return np.concatenate([np.c_[ring, np.full(len(a), z)] for z in (-length / 2, length / 2)])
    raise UserError("a collision geometry is neither a mesh, a box, a sphere nor a cylinder")


def collision_points(urdf: Path) -> tuple[np.ndarray, np.ndarray]:
    """The collision geometry of a URDF's first link as points in the link frame, and its centre of mass."""
    try:
        link = ET.parse(urdf).getroot().find("link")
    except (ET.ParseError, OSError) as exc:
        raise UserError(f"malformed object file {urdf}: {exc}") from None
    parts = []
    for collision in link.findall("collision") if link is not None else []:
        origin = collision.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
        parts.append(_shape_points(collision.find("geometry"), urdf.parent) @ _rotation(rpy).T + xyz)
    if not parts:
        raise UserError(f"object file {urdf} has no collision geometry to measure")
    inertial = link.find("inertial/origin")
    com = _floats(inertial.get("xyz") if inertial is not None else None, (0.0, 0.0, 0.0))
    return np.concatenate(parts), com


@dataclass(frozen=True)
class RestingSize:
    """An object's extent lying on its most stable face: the longer and shorter side of its smallest
    footprint rectangle, and its height above the floor, in metres."""

    length: float
    width: float
    height: float

    def as_list(self) -> list[float]:
        return [self.length, self.width, self.height]


def _faces(points: np.ndarray):
    """The convex hull's faces: (outward unit normal n, offset d with n.x + d = 0 on the face, its points)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    planes: dict[tuple, list[int]] = {}
    for simplex, equation in zip(hull.simplices, hull.equations, strict=True):
        planes.setdefault(tuple(np.round(equation, 7)), []).extend(simplex.tolist())
    for equation, indices in planes.items():
        yield np.array(equation[:3]), equation[3], points[sorted(set(indices))]


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    """(3, 2): two unit vectors spanning the plane of ``normal``, as columns."""
    u = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    return np.c_[u, np.cross(normal, u)]


def _in_face(p: np.ndarray, normal: np.ndarray, face: np.ndarray) -> bool:
    """Whether ``p`` (on the face's plane) lies within the face's polygon, edges included."""
    import cv2

    basis = _plane_basis(normal)
    polygon = cv2.convexHull((face @ basis).astype(np.float32))
    pu, pv = p @ basis
    return cv2.pointPolygonTest(polygon, (float(pu), float(pv)), True) >= -1e-5


def resting_face(points: np.ndarray, com: np.ndarray) -> np.ndarray:
    """The outward normal of the hull face that holds the centre of mass lowest above the floor (among faces
    the centre of mass projects into: those the object can rest on)."""
    best = None
    for normal, offset, face in _faces(points):
        height = -(normal @ com + offset)
        if (best is None or height < best[0]) and _in_face(com + height * normal, normal, face):
            best = (height, normal)
    return best[1]


def resting_size(points: np.ndarray, com: np.ndarray) -> RestingSize:
    """The extent of ``points`` resting on its most stable face (``resting_face``)."""
    import cv2

    normal = resting_face(points, com)
    flat = (points @ _plane_basis(normal)).astype(np.float32)
    _, (a, b), _ = cv2.minAreaRect(flat)
    up = -(points @ normal)
    return RestingSize(float(max(a, b)), float(min(a, b)), float(up.max() - up.min()))


def upright(normal: np.ndarray) -> np.ndarray:
    """The rotation matrix that turns the face with outward ``normal`` to face straight down (-z)."""
    down = np.array([0.0, 0.0, -1.0])
    axis, cos = np.cross(normal, down), float(normal @ down)
    if np.linalg.norm(axis) < 1e-9:
        return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    sin = math.sqrt(max(0.0, 1 - cos * cos))
    return np.eye(3) + sin * k + (1 - cos) * k @ k


def object_size(urdf: Path) -> RestingSize:
    """The size of the object a URDF describes, lying in its most stable pose."""
    return resting_size(*collision_points(Path(urdf)))
