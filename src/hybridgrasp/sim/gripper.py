"""A floating parallel-jaw gripper on a Cartesian gantry (x, y, z, yaw), position-controlled.

The gantry joints stand in for an arm: they move the tool centre point (TCP, between the fingertips)
with bounded speed and force, so contacts push back as they would on a real robot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from hybridgrasp.sim._bullet import BulletClient
from hybridgrasp.sim.config import GripperConfig, MotionConfig

X, Y, Z, YAW, LEFT, RIGHT = range(6)
PARK_HEIGHT = 1.2  # above the camera, hence never in its image
GANTRY_FORCE = 400.0
GANTRY_SPEED = 1.0
STALL_TRAVEL = 2.5e-4  # jaws count as stopped once they move less than this in 50 ms
REACHED = 2e-3
CONTACT_DISTANCE = 1e-4


@dataclass(frozen=True)
class DescentResult:
    """Where a guarded descent ended and what stopped it."""

    height: float
    contact_body: int | None


class Jaws:
    """The two prismatic fingers, whatever carries them: ``body``, ``left``, ``right`` and ``gripper_links``
    (links whose contacts count as the gripper touching something) are set by the subclass."""

    p: BulletClient
    cfg: GripperConfig
    motion: MotionConfig
    dt: float
    step: Callable[[], None]
    body: int
    left: int
    right: int
    gripper_links: tuple[int, ...]

    def _setup_fingers(self) -> None:
        for link in (self.left, self.right):
            self.p.changeDynamics(self.body, link, lateralFriction=self.cfg.finger_friction,
                                  spinningFriction=self.cfg.finger_spinning_friction)

    def _command_fingers(self, half_gap: float, speed: float, force: float) -> None:
        p = self.p
        for joint in (self.left, self.right):
            p.setJointMotorControl2(self.body, joint, p.POSITION_CONTROL, targetPosition=half_gap,
                                    force=force, maxVelocity=speed)

    def half_gap(self) -> float:
        return 0.5 * (self.p.getJointState(self.body, self.left)[0] + self.p.getJointState(self.body, self.right)[0])

    def touching(self, links: tuple[int, ...] | None = None) -> set[int]:
        """Bodies in contact with the given gripper links (the palm and fingers by default)."""
        found = set()
        for link in links or self.gripper_links:
            for contact in self.p.getContactPoints(bodyA=self.body, linkIndexA=link):
                if contact[8] <= CONTACT_DISTANCE:  # Bullet also reports points still a few mm apart
                    found.add(contact[2])
        return found

    def close(self) -> None:
        """Close the jaws with the configured force until they stop moving (or fully close)."""
        self._command_fingers(0.0, speed=self.cfg.closing_speed / 2, force=self.cfg.grip_force)
        window = max(1, int(0.05 / self.dt))
        history = [self.half_gap()]
        for _ in range(int(self.motion.close_timeout / self.dt)):
            self.step()
            history.append(self.half_gap())
            if len(history) > window and abs(history[-1 - window] - history[-1]) < STALL_TRAVEL:
                break


class FloatingGripper(Jaws):
    """Builds the gripper in a PyBullet client and runs the motion primitives of one grasp."""

    left, right, gripper_links = LEFT, RIGHT, (YAW, LEFT, RIGHT)

    def __init__(self, client: BulletClient, config: GripperConfig, motion: MotionConfig, time_step: float,
                 step: Callable[[], None]) -> None:
        self.p = client
        self.step = step
        self.cfg = config
        self.motion = motion
        self.dt = time_step
        self.body = self._build()
        self._setup_fingers()

    def _build(self) -> int:
        p, c = self.p, self.cfg
        half_open = c.max_opening / 2
        palm_half = [half_open + c.finger_thickness + 0.01, c.finger_width / 2 + 0.01, c.palm_height / 2]
        palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=palm_half,
                                      collisionFramePosition=[0, 0, c.finger_length + c.palm_height / 2])
        finger_half = [c.finger_thickness / 2, c.finger_width / 2, c.finger_length / 2]
        # Finger joint q is the gap half-width: each link frame sits on its pad's inner face.
        fingers = [
            p.createCollisionShape(p.GEOM_BOX, halfExtents=finger_half,
                                   collisionFramePosition=[side * c.finger_thickness / 2, 0, c.finger_length / 2])
            for side in (-1, 1)
        ]
        finger_mass = 0.1 * c.mass
        body = p.createMultiBody(
            baseMass=0,
            basePosition=[0, 0, 0],
            linkMasses=[0.5, 0.5, 0.5, c.mass - 2 * finger_mass, finger_mass, finger_mass],
            linkCollisionShapeIndices=[-1, -1, -1, palm, *fingers],
            linkVisualShapeIndices=[-1] * 6,
            linkPositions=[[0, 0, 0]] * 6,
            linkOrientations=[[0, 0, 0, 1]] * 6,
            linkInertialFramePositions=[[0, 0, 0]] * 6,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 6,
            linkParentIndices=[0, 1, 2, 3, 4, 4],
            linkJointTypes=[p.JOINT_PRISMATIC] * 3 + [p.JOINT_REVOLUTE] + [p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [-1, 0, 0], [1, 0, 0]],
        )
        for link in (LEFT, RIGHT):
            p.setCollisionFilterPair(body, body, YAW, link, 0)
        p.setCollisionFilterPair(body, body, LEFT, RIGHT, 0)
        return body

    def teleport(self, x: float, y: float, z: float, yaw: float, half_gap: float) -> None:
        """Put the gripper at a pose instantly (no physics), holding it there under motor control."""
        for joint, value in zip((X, Y, Z, YAW, LEFT, RIGHT), (x, y, z, yaw, half_gap, half_gap), strict=True):
            self.p.resetJointState(self.body, joint, value, 0.0)
        self._command_gantry(x, y, z, yaw)
        self._command_fingers(half_gap, speed=self.cfg.closing_speed / 2, force=self.cfg.grip_force)

    def approach(self, x: float, y: float, z: float, yaw: float, target_z: float,
                 obstacles: set[int]) -> None:
        """Put the open jaws above the grasp at height ``z``: the gantry reaches everywhere, never fails."""
        self.teleport(x, y, z, yaw, self.cfg.max_opening / 2)

    def park(self) -> None:
        """Move out of the camera's view (above it)."""
        self.teleport(0.0, 0.0, PARK_HEIGHT, 0.0, self.cfg.max_opening / 2)

    def _command_gantry(self, x: float, y: float, z: float, yaw: float, z_speed: float = GANTRY_SPEED) -> None:
        p = self.p
        for joint, target, speed in ((X, x, GANTRY_SPEED), (Y, y, GANTRY_SPEED), (Z, z, z_speed),
                                     (YAW, yaw, 4 * GANTRY_SPEED)):
            p.setJointMotorControl2(self.body, joint, p.POSITION_CONTROL, targetPosition=target,
                                    force=GANTRY_FORCE, maxVelocity=speed, positionGain=0.3)

    def height(self) -> float:
        return self.p.getJointState(self.body, Z)[0]

    def descend(self, x: float, y: float, yaw: float, target_z: float) -> DescentResult:
        """Guarded move down to ``target_z``: stops at the first contact, returning what was hit."""
        start = self.height()
        self._command_gantry(x, y, target_z, yaw, z_speed=self.motion.descend_speed)
        steps = int(math.ceil((start - target_z) / self.motion.descend_speed / self.dt)) + 60
        for _ in range(steps):
            self.step()
            hit = self.touching()
            if hit:
                z = self.height()
                self._command_gantry(x, y, z, yaw)
                return DescentResult(z, min(hit))
            if abs(self.height() - target_z) < 5e-4:
                break
        return DescentResult(self.height(), None)

    def lift(self, x: float, y: float, yaw: float) -> None:
        """Raise the jaws by the configured lift height at the configured speed."""
        m = self.motion
        target = self.height() + m.lift_height
        self._command_gantry(x, y, target, yaw, z_speed=m.lift_speed)
        for _ in range(int(math.ceil(m.lift_height / m.lift_speed / self.dt)) + 30):
            self.step()
            if abs(self.height() - target) < REACHED:
                break
