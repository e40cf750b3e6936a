"""The paper's arm (section 5.1): a FANUC LR Mate 200iD carrying the parallel-jaw gripper at ``tool0``.

The arm's description is read from a folder the user names (``--robot-dir`` or ``HYBRIDGRASP_ROBOT_DIR``)
holding ``lrmate200id.urdf`` and its meshes; the project never ships those files. From it we build, once
per machine and cached, a URDF for PyBullet with

- each link's geometry replaced by the convex hull of its collision mesh, vertices snapped to a 5 mm grid
  (within 3 mm of the mesh; 30-130 vertices a link instead of thousands): loading drops from about 45 ms to
  about 4 ms, which matters because every episode rebuilds the world, and the same hull is rendered, so the
  "arm never in the depth image" check is made on a shape at least as large as what collides;
- the gripper of ``GripperConfig`` (palm, two prismatic fingers) fixed to ``tool0`` and a ``tcp`` frame
  between the fingertips, where inverse kinematics aims.

Grasps are planned as a vertical column of inverse-kinematics solutions above the grasp point (tool pointing
down, every 2 cm from the grasp depth to the top of the lift) and executed with joint-space motion
within the joint limits, at a fraction of the datasheet joint speeds; see docs/simulator.md.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.sim._bullet import BulletClient
from hybridgrasp.sim.config import ArmConfig, GripperConfig, MotionConfig
from hybridgrasp.sim.grasp import Failure
from hybridgrasp.sim.gripper import DescentResult, Jaws

ROBOT_DIR_ENV = "HYBRIDGRASP_ROBOT_DIR"
ARM_URDF = "lrmate200id.urdf"
ARM_JOINTS = tuple(f"joint_{i}" for i in range(1, 7))
TOOL_LINK = "tool0"
HULL_GRID = 0.005
FORMAT_VERSION = 1  # of the built URDF; part of its cache key
PARK = (0.0, -0.55, -0.75, 0.0, -0.85, 0.0)
"""Joint angles where the arm waits while the camera takes its image: upper arm leaning back, forearm raised,
the gripper 39-54 cm up over the bin's -x edge, where the view cone is narrow; every link stays outside the
camera's view cone (tested by rendering)."""
HOME = (0.0, 0.2, -0.4, 0.0, -1.1, 0.0)
"""Bent seed pose for inverse kinematics: elbow up, tool roughly down over the bin."""
IK_ROUNDS = 12
COLUMN_STEP = 0.02
COLUMN_ROUNDS = 4
ORIENTATION_TOLERANCE = math.radians(1.0)
SETTLE_STEPS = 24
APPROACH_SPEED = 0.6
"""m/s of the move down from above the grasp point to where the guarded descent starts."""


@dataclass(frozen=True)
class ArmDescription:
    """A checked robot folder: the URDF's text and each link's collision mesh."""

    folder: Path
    urdf: Path
    text: str
    meshes: tuple[tuple[str, Path], ...]


def resolve_robot_dir(robot_dir: Path | None) -> Path:
    """The folder given on the command line, else the one in HYBRIDGRASP_ROBOT_DIR."""
    if robot_dir is not None:
        return robot_dir
    env = os.environ.get(ROBOT_DIR_ENV)
    if not env:
        raise UserError(f"--robot lrmate200id needs the arm's description: pass --robot-dir DIR or set "
                        f"{ROBOT_DIR_ENV} (a folder holding {ARM_URDF} and its meshes)")
    return Path(env)


@functools.cache
def load_arm(folder: Path) -> ArmDescription:
    """Read and check a robot folder; every problem is a one-line UserError naming what is wrong."""
    folder = Path(folder).expanduser().resolve()
    urdf = folder / ARM_URDF
    if not folder.is_dir():
        raise UserError(f"robot folder {folder} does not exist")
    if not urdf.is_file():
        raise UserError(f"robot folder {folder} has no {ARM_URDF}")
    text = urdf.read_text(errors="replace")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise UserError(f"{urdf} is not valid URDF (XML): {exc}") from None
    if root.tag != "robot":
        raise UserError(f"{urdf} is not a URDF: its root element is <{root.tag}>, not <robot>")
    links = {link.get("name") for link in root.iter("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    for name in ARM_JOINTS:
        joint = joints.get(name)
        if joint is None or joint.get("type") != "revolute":
            raise UserError(f"{urdf} has no revolute joint {name!r}: not an LR Mate 200iD description")
        limit = joint.find("limit")
        if limit is None or any(limit.get(k) is None for k in ("lower", "upper", "velocity")):
            raise UserError(f"{urdf}: joint {name!r} has no lower/upper/velocity limits")
    if TOOL_LINK not in links:
        raise UserError(f"{urdf} has no {TOOL_LINK!r} link to mount the gripper on")
    meshes = []
    for link in root.iter("link"):
        mesh = link.find("collision/geometry/mesh")
        if mesh is None:
            continue
        path = folder / mesh.get("filename", "")
        if not path.is_file():
            raise UserError(f"{urdf}: link {link.get('name')!r} names mesh {mesh.get('filename')!r}, "
                            f"which is not in {folder}")
        meshes.append((link.get("name"), path))
    if not meshes:
        raise UserError(f"{urdf} has no collision meshes")
    return ArmDescription(folder, urdf, text, tuple(meshes))


def read_stl(path: Path) -> np.ndarray:
    """Vertices (N, 3) of a binary or ASCII STL file."""
    data = path.read_bytes()
    if len(data) >= 84:
        count = int.from_bytes(data[80:84], "little")
        if 84 + 50 * count == len(data) and count > 0:
            record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
            return np.frombuffer(data, record, count, 84)["vertices"].reshape(-1, 3).astype(np.float64)
    numbers = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
    if not numbers:
        raise UserError(f"{path} is not a readable STL mesh")
    try:
        return np.array(numbers, dtype=np.float64)
    except ValueError:
        raise UserError(f"{path} is not a readable STL mesh") from None


def hull_obj(points: np.ndarray, grid: float = HULL_GRID) -> str:
    """The convex hull of ``points``, vertices snapped to ``grid``, as Wavefront OBJ text (faces outward)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        first = ConvexHull(points)
        snapped = np.unique(np.round(points[first.vertices] / grid) * grid, axis=0)
        hull = ConvexHull(snapped)
    except (QhullError, ValueError) as exc:
        raise UserError(f"a robot mesh has no solid convex hull: {str(exc).splitlines()[0]}") from None
    index = {int(j): i + 1 for i, j in enumerate(hull.vertices)}
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in snapped[hull.vertices]]
    for simplex, plane in zip(hull.simplices, hull.equations, strict=True):
        a, b, c = snapped[simplex]
        if np.dot(np.cross(b - a, c - a), plane[:3]) < 0:
            simplex = simplex[[0, 2, 1]]
        lines.append("f " + " ".join(str(index[int(k)]) for k in simplex))
    return "\n".join(lines) + "\n"


def _box(parent: ET.Element, tag: str, size, xyz, rgba: str | None = None) -> None:
    element = ET.SubElement(parent, tag)
    ET.SubElement(element, "origin", xyz=" ".join(f"{v:.6f}" for v in xyz), rpy="0 0 0")
    ET.SubElement(ET.SubElement(element, "geometry"), "box", size=" ".join(f"{v:.6f}" for v in size))
    if rgba:
        ET.SubElement(element, "material", name=f"grey{rgba}").append(ET.Element("color", rgba=rgba))


def _link(root: ET.Element, name: str, mass: float, size=None, xyz=(0, 0, 0)) -> None:
    link = ET.SubElement(root, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(f"{v:.6f}" for v in xyz), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=f"{mass:.6f}")
    sx, sy, sz = size or (0.01, 0.01, 0.01)
    i = [mass / 12 * (b * b + c * c) for b, c in ((sy, sz), (sx, sz), (sx, sy))]
    ET.SubElement(inertial, "inertia", ixx=f"{i[0]:.3e}", ixy="0", ixz="0", iyy=f"{i[1]:.3e}", iyz="0",
                  izz=f"{i[2]:.3e}")
    if size is not None:
        _box(link, "visual", size, xyz, "0.2 0.2 0.2 1")
        _box(link, "collision", size, xyz)


def _joint(root: ET.Element, name: str, kind: str, parent: str, child: str, xyz, axis=None,
           limit: dict | None = None) -> None:
    joint = ET.SubElement(root, "joint", name=name, type=kind)
    ET.SubElement(joint, "origin", xyz=" ".join(f"{v:.6f}" for v in xyz), rpy="0 0 0")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    if axis is not None:
        ET.SubElement(joint, "axis", xyz=" ".join(str(v) for v in axis))
    if limit is not None:
        ET.SubElement(joint, "limit", **{k: f"{v:.6f}" for k, v in limit.items()})


def tool_length(gripper: GripperConfig) -> float:
    """Distance from tool0 to the TCP (between the fingertips): palm plus fingers."""
    return gripper.palm_height + gripper.finger_length


def build_robot_urdf(description: ArmDescription, gripper: GripperConfig, cache: Path | None = None) -> Path:
    """The arm with hull geometry and the gripper at tool0, written once into a cache folder keyed by the
    description and the gripper's dimensions; returns the URDF's path."""
    key = hashlib.sha256(f"{FORMAT_VERSION}|{HULL_GRID}|{gripper!r}|".encode() + description.text.encode())
    for _, mesh in description.meshes:
        key.update(mesh.read_bytes())
    folder = (cache or Path(tempfile.gettempdir()) / "hybridgrasp-robots") / key.hexdigest()[:16]
    urdf = folder / "robot.urdf"
    if urdf.is_file():
        return urdf
    folder.mkdir(parents=True, exist_ok=True)
    root = ET.fromstring(description.text)
    hulls = {}
    for link, mesh in description.meshes:
        obj = folder / f"{link}.obj"
        _write_atomic(obj, hull_obj(read_stl(mesh)))
        hulls[link] = obj
    for link in root.iter("link"):
        for mesh in link.iter("mesh"):
            if link.get("name") in hulls:
                mesh.set("filename", str(hulls[link.get("name")]))
                mesh.attrib.pop("scale", None)
    c = gripper
    half_open = c.max_opening / 2
    finger_mass = 0.1 * c.mass
    palm = (2 * (half_open + c.finger_thickness + 0.01), c.finger_width + 0.02, c.palm_height)
    _link(root, "gripper_palm", c.mass - 2 * finger_mass, palm, (0, 0, c.palm_height / 2))
    _joint(root, "tool0-gripper", "fixed", TOOL_LINK, "gripper_palm", (0, 0, 0))
    finger = (c.finger_thickness, c.finger_width, c.finger_length)
    tip = tool_length(c)
    for name, side in (("finger_left", -1), ("finger_right", 1)):
        # The joint value is the gap half-width, as on the floating gripper: the link frame sits on the pad's
        # inner face at the fingertip, the pad extends outward and up (tool0 z points down, to the tip).
        _link(root, name, finger_mass, finger, (side * c.finger_thickness / 2, 0, -c.finger_length / 2))
        _joint(root, f"gripper-{name}", "prismatic", "gripper_palm", name, (0, 0, tip), (side, 0, 0),
               {"lower": 0.0, "upper": half_open, "velocity": c.closing_speed, "effort": c.grip_force})
    _link(root, "tcp", 1e-3)
    _joint(root, "gripper-tcp", "fixed", "gripper_palm", "tcp", (0, 0, tip))
    _write_atomic(urdf, ET.tostring(root, encoding="unicode"))
    return urdf


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)  # workers building the same cache at once each see a whole file


def robot_urdf(robot_dir: Path | None, gripper: GripperConfig) -> Path:
    """Resolve, check and build: the URDF PyBullet loads for ``--robot lrmate200id``."""
    return build_robot_urdf(load_arm(resolve_robot_dir(robot_dir)), gripper)


def tool_down(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of the tool pointing straight down with its closing axis at world ``yaw``:
    a yaw about world z after a half turn about x."""
    h = yaw / 2
    return (math.cos(h), math.sin(h), 0.0, 0.0)  # (w, x, y, z): (cos h, 0, 0, sin h) * (0, 1, 0, 0)


def _angle_between(a, b) -> float:
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2 * math.acos(min(1.0, dot))


@dataclass
class Column:
    """Joint solutions for the tool pointing down at (x, y, yaw), at heights ``z[0] < z[1] < ...``."""

    z: np.ndarray
    q: np.ndarray

    def at(self, height: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles at ``height``, interpolated linearly between the solved heights (clamped at the ends),
        and their rate of change with height there."""
        i = min(max(int(np.searchsorted(self.z, height)) - 1, 0), len(self.z) - 2)
        span = self.z[i + 1] - self.z[i]
        s = min(max((height - self.z[i]) / span, 0.0), 1.0)
        delta = self.q[i + 1] - self.q[i]
        return self.q[i] + s * delta, delta / span


class ArmGripper(Jaws):
    """The LR Mate 200iD with the jaws at tool0: plans a grasp by inverse kinematics and runs it with
    joint-space motion; the same primitives (approach, guarded descent, close, lift) as the floating gripper."""

    def __init__(self, client: BulletClient, urdf: Path, gripper: GripperConfig, motion: MotionConfig,
                 arm: ArmConfig, time_step: float, step: Callable[[], None]) -> None:
        self.p = client
        self.step = step
        self.cfg = gripper
        self.motion = motion
        self.arm = arm
        self.dt = time_step
        p = client
        self.body = p.loadURDF(str(urdf), [arm.base_x, 0.0, arm.base_height],
                               p.getQuaternionFromEuler([0, 0, 0]), useFixedBase=True)
        info = [p.getJointInfo(self.body, j) for j in range(p.getNumJoints(self.body))]
        joint = {i[1].decode(): i[0] for i in info}
        link = {i[12].decode(): i[0] for i in info}
        self.joints = [joint[name] for name in ARM_JOINTS]
        movable = [i[0] for i in info if i[2] != p.JOINT_FIXED]
        self._ik_slots = [movable.index(j) for j in self.joints]
        self.lower = np.array([info[j][8] for j in self.joints])
        self.upper = np.array([info[j][9] for j in self.joints])
        self.max_speed = np.array([info[j][11] for j in self.joints]) * arm.speed_fraction
        self.effort = [max(info[j][10], 1.0) for j in self.joints]
        self.left, self.right = joint["gripper-finger_left"], joint["gripper-finger_right"]
        self.tcp = link["tcp"]
        self.palm = link["gripper_palm"]
        self.gripper_links = (self.palm, self.left, self.right)
        self.links = tuple(range(-1, p.getNumJoints(self.body)))
        self._setup_fingers()
        self.column: Column | None = None
        self.park()

    # -- state -------------------------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        return np.array([s[0] for s in self.p.getJointStates(self.body, self.joints)])

    def _set_joints(self, q) -> None:
        for j, value in zip(self.joints, q, strict=True):
            self.p.resetJointState(self.body, j, float(value), 0.0)

    def _command(self, q, dq=None) -> None:
        self.p.setJointMotorControlArray(
            self.body, self.joints, self.p.POSITION_CONTROL, targetPositions=[float(v) for v in q],
            targetVelocities=[0.0] * 6 if dq is None else [float(v) for v in dq], forces=self.effort,
            positionGains=[0.6] * 6, velocityGains=[1.0] * 6)

    def tcp_pose(self) -> tuple[np.ndarray, tuple]:
        state = self.p.getLinkState(self.body, self.tcp, computeForwardKinematics=True)
        return np.array(state[4]), state[5]

    def height(self) -> float:
        return float(self.tcp_pose()[0][2])

    def park(self) -> None:
        """Back to the parking pose, out of the camera's view, jaws open (instant: nothing depends on the
        return move, since the next thing that happens is a new image)."""
        self._set_joints(PARK)
        self._command(PARK)
        half = self.cfg.max_opening / 2
        for j in (self.left, self.right):
            self.p.resetJointState(self.body, j, half, 0.0)
        self._command_fingers(half, speed=self.cfg.closing_speed / 2, force=self.cfg.grip_force)
        self.column = None

    # -- inverse kinematics ------------------------------------------------------------------------------
    def solve(self, position, yaw: float, seed, rounds: int = IK_ROUNDS) -> tuple[np.ndarray, float, float]:
        """Joint angles putting the TCP at ``position`` with the tool down at ``yaw``, iterated from ``seed``;
        returns (q, position error m, orientation error rad). The arm's live state is restored after."""
        saved = [s[:2] for s in self.p.getJointStates(self.body, self.joints)]
        target = tool_down(yaw)
        q = np.asarray(seed, dtype=np.float64)
        try:
            for _ in range(rounds):
                self._set_joints(q)
                full = self.p.calculateInverseKinematics(self.body, self.tcp, list(position), list(target),
                                                         maxNumIterations=100, residualThreshold=1e-6)
                q = np.clip(np.array([full[k] for k in self._ik_slots]), self.lower, self.upper)
            self._set_joints(q)
            where, orientation = self.tcp_pose()
        finally:
            for j, (angle, speed) in zip(self.joints, saved, strict=True):
                self.p.resetJointState(self.body, j, angle, speed)
        return q, float(np.linalg.norm(where - np.asarray(position))), _angle_between(orientation, target)

    def plan_column(self, x: float, y: float, yaw: float, low: float, high: float) -> Column | None:
        """Solutions from ``low`` to ``high`` above (x, y); None where any height is out of reach. Both jaw
        orders (yaw, then yaw + pi) are tried: the jaws are symmetric, the wrist is not."""
        heights = np.linspace(low, high, max(2, int(math.ceil((high - low) / COLUMN_STEP)) + 1))
        for option in (yaw, yaw + math.pi if yaw <= 0 else yaw - math.pi):
            q, error, turn = self.solve((x, y, high), option, HOME)
            solutions = [q]
            for z in heights[::-1][1:]:
                if error > self.arm.ik_tolerance or turn > ORIENTATION_TOLERANCE:
                    break
                q, error, turn = self.solve((x, y, z), option, solutions[-1], rounds=COLUMN_ROUNDS)
                solutions.append(q)
            else:
                if error <= self.arm.ik_tolerance and turn <= ORIENTATION_TOLERANCE:
                    return Column(heights, np.array(solutions[::-1]))
        return None

    # -- motion ------------------------------------------------------------------------------------------
    def approach(self, x: float, y: float, z: float, yaw: float, target_z: float,
                 obstacles: set[int]) -> Failure | None:
        """Plan the column from ``target_z`` to the top of the lift, move in joint space from the parking pose
        to its top (above the grasp point), then straight down to ``z`` where the guarded descent begins; a
        failure reason if out of reach or if anything was touched on the way."""
        top = max(z, target_z) + self.motion.lift_height
        self.column = self.plan_column(x, y, yaw, target_z, top)
        if self.column is None:
            return Failure.UNREACHABLE
        goal = self.column.at(top)[0]
        start = self.joint_positions()
        duration = float(np.max(np.abs(goal - start) / self.max_speed))
        steps = max(1, int(math.ceil(duration / self.dt)))
        velocity = (goal - start) / (steps * self.dt)
        for i in range(1, steps + SETTLE_STEPS + 1):
            s = min(i, steps) / steps
            self._command(start + s * (goal - start), velocity if i <= steps else None)
            self.step()
            if i % 4 == 0 and self.touching(self.links) & obstacles:  # any arm or gripper link
                return Failure.COLLIDED
        if self._vertical(z, APPROACH_SPEED, guarded=True).contact_body is not None:
            return Failure.COLLIDED  # something stands above the descent's start: a wall, another object
        return None

    def _vertical(self, target_z: float, speed: float, guarded: bool) -> DescentResult:
        """Move the TCP straight up or down to ``target_z`` along the planned column."""
        start = self.height()
        distance = abs(target_z - start)
        steps = max(1, int(math.ceil(distance / speed / self.dt)))
        direction = math.copysign(1.0, target_z - start)
        for i in range(1, steps + SETTLE_STEPS + 1):
            z = start + direction * min(i * self.dt * speed, distance)
            q, rate = self.column.at(z)
            self._command(q, rate * direction * speed if i <= steps else None)
            self.step()
            if guarded:
                hit = self.touching()
                if hit:
                    here = self.joint_positions()
                    self._command(here)
                    return DescentResult(self.height(), min(hit))
            if i > steps and abs(self.height() - target_z) < 5e-4:
                break
        return DescentResult(self.height(), None)

    def descend(self, x: float, y: float, yaw: float, target_z: float) -> DescentResult:
        return self._vertical(target_z, self.motion.descend_speed, guarded=True)

    def lift(self, x: float, y: float, yaw: float) -> None:
        top = min(self.height() + self.motion.lift_height, float(self.column.z[-1]))
        self._vertical(top, self.motion.lift_speed, guarded=False)


__all__ = ["ARM_URDF", "ROBOT_DIR_ENV", "ArmDescription", "ArmGripper", "build_robot_urdf", "load_arm",
           "resolve_robot_dir", "robot_urdf", "tool_down"]
