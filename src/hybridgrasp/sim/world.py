"""The PyBullet bin: table, bin walls, camera, gripper and the dropped objects (paper section 5.1)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.sim._bullet import connect, pb
from hybridgrasp.sim.camera import Camera, CameraIntrinsics, world_yaw
from hybridgrasp.sim.config import SimConfig
from hybridgrasp.sim.grasp import Failure, Grasp, GraspOutcome
from hybridgrasp.sim.gripper import FloatingGripper
from hybridgrasp.sim.objects import ObjectSet, ObjectSpec

if TYPE_CHECKING:
    from hybridgrasp.sim.arm import ArmGripper

WALL_THICKNESS = 0.02
BACKGROUND = -1


@dataclass(frozen=True)
class Frame:
    """One camera frame: metric depth and the segmentation (index into the placed objects, -1 elsewhere)."""

    depth: np.ndarray
    segmentation: np.ndarray


def make_camera(config: SimConfig) -> Camera:
    s = config.scene
    intrinsics = CameraIntrinsics.from_fov(s.image_size, s.image_size, s.fov_deg)
    return Camera(intrinsics=intrinsics, position=(0.0, 0.0, s.camera_height), near=s.near, far=s.far)


def random_quaternion(rng: np.random.Generator) -> list[float]:
    """A rotation drawn uniformly (Shoemake's method), as (x, y, z, w)."""
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    return [a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2),
            b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)]


def check_robot(config: SimConfig):
    """The URDF to load for the configured robot (None for the floating gripper), built and checked: a
    missing or malformed robot folder is a UserError here."""
    if config.robot == "floating":
        return None
    from hybridgrasp.sim.arm import robot_urdf

    return robot_urdf(config.robot_dir, config.gripper)


class BinWorld:
    """One simulated bin; every episode is rebuilt from scratch so that a seed alone fixes what happens."""

    def __init__(self, config: SimConfig, objects: ObjectSet) -> None:
        self.config = config
        self.objects = objects
        self.camera = make_camera(config)
        self.p = connect()
        self.bodies: list[int] = []
        self.names: list[str] = []
        self._static: set[int] = set()
        self.gripper: FloatingGripper | ArmGripper | None = None
        self.robot_urdf = check_robot(config)
        self.settle_time = 0.0
        self.left_out: list[str] = []
        """Packed objects that found no room in the last scene."""
        self.outside: list[str] = []
        """Objects of the last scene that came to rest in the bin but outside the grasp area (left in play,
        counted: the camera sees the whole bin floor)."""
        self.fell_out: list[str] = []
        """Objects of the last scene that came to rest out of the bin (taken out, counted as lost)."""
        self._steps = 0
        self._saved: tuple[int, int] | None = None
        """The bin as the probes of this scene state found it: PyBullet's saved state and the step count."""

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the episode began (the episode clock)."""
        return self._steps * self.config.physics.time_step

    def step(self) -> None:
        self.p.stepSimulation()
        self._steps += 1

    def _forget_probes(self) -> None:
        """The scene is about to change for real: the state the probes restore is stale."""
        if self._saved is not None:
            self.p.removeState(self._saved[0])
            self._saved = None

    def close(self) -> None:
        if self.p is not None:
            self._forget_probes()
            self.p.disconnect()
            self.p = None

    def _build_static(self) -> None:
        p, s = self.p, self.config.scene
        self._forget_probes()
        p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=self.config.physics.time_step,
                                    numSolverIterations=self.config.physics.solver_iterations,
                                    solverResidualThreshold=self.config.physics.solver_residual,
                                    deterministicOverlappingPairs=1)
        table = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE))
        half, wall_h = s.bin_size / 2, s.bin_wall_height
        walls = []
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            extents = [WALL_THICKNESS / 2, half + WALL_THICKNESS, wall_h / 2] if sx else \
                [half + WALL_THICKNESS, WALL_THICKNESS / 2, wall_h / 2]
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=extents)
            visual = p.createVisualShape(p.GEOM_BOX, halfExtents=extents)
            offset = half + WALL_THICKNESS / 2
            walls.append(p.createMultiBody(0, shape, visual, [sx * offset, sy * offset, wall_h / 2]))
        self._static = {table, *walls}
        phys = self.config.physics
        for body in self._static:
            p.changeDynamics(body, -1, lateralFriction=phys.floor_friction,
                             rollingFriction=phys.floor_rolling_friction)

    def _drop(self, spec: ObjectSpec, rng: np.random.Generator, layer: int) -> int:
        s = self.config.scene
        xy = rng.uniform(-s.grasp_half_extent, s.grasp_half_extent, size=2)
        pose = [float(xy[0]), float(xy[1]), s.drop_height + 0.08 * layer]
        return self._load(spec, pose, random_quaternion(rng))

    def _load(self, spec: ObjectSpec, position, orientation) -> int:
        try:
            return self.p.loadURDF(str(spec.urdf), position, orientation)
        except pb.error:
            raise UserError(f"PyBullet could not load object {spec.name!r} from {spec.urdf}") from None

    def settle(self) -> float:
        """Simulate until every object is at rest (checked every 8 steps, at most settle_max_time); the seconds
        it took."""
        phys = self.config.physics
        steps = int(phys.settle_max_time / phys.time_step)
        self._forget_probes()
        for i in range(steps):
            self.step()
            if i % 8 == 7 and self._at_rest():
                return (i + 1) * phys.time_step
        return steps * phys.time_step

    def _at_rest(self) -> bool:
        limit = self.config.physics.rest_speed
        for body in self.bodies:
            lin, ang = self.p.getBaseVelocity(body)
            if max(abs(c) for c in lin) > limit or max(abs(c) for c in ang) > 10 * limit:
                return False
        return True

    def reset(self, rng: np.random.Generator, names: tuple[str, ...]) -> None:
        """A fresh bin with the named objects dropped at random poses and simulated until at rest."""
        self._build_static()
        self._steps = 0
        self.gripper = self._make_gripper()
        self.gripper.park()
        self.bodies, self.names = [], []
        layout = self.config.scene.layout
        if layout == "single":
            for layer, name in enumerate(names):
                self.bodies.append(self._drop(self.objects.by_name(name), rng, layer))
                self.names.append(name)
        else:
            self._place(layout, names, rng)
        self.settle_time = self.settle()
        self.fell_out = self.remove_lost()
        self.outside = self.outside_grasp_area()

    def _place(self, layout: str, names: tuple[str, ...], rng: np.random.Generator) -> None:
        """A pile or a packed scene; packed objects that found no room are left out (see ``left_out``)."""
        from hybridgrasp.sim.layouts import packed_poses, pile_positions

        specs = [self.objects.by_name(n) for n in names]
        if layout == "pile":
            poses = [(xyz, random_quaternion(rng)) for xyz in pile_positions(self.config.scene, len(specs), rng)]
        else:
            poses = packed_poses(self.config.scene, [s.urdf for s in specs], rng)
        self.left_out = [s.name for s, pose in zip(specs, poses, strict=True) if pose is None]
        for spec, pose in zip(specs, poses, strict=True):
            if pose is not None:
                self.bodies.append(self._load(spec, *pose))
                self.names.append(spec.name)

    def remove_lost(self) -> list[str]:
        """Take out the objects that left the bin (over a wall or through the floor); their names."""
        s = self.config.scene
        if s.layout == "single":  # the paper's scenes take nothing out
            return []
        lost = []
        for i in reversed(range(len(self.bodies))):
            x, y, z = self.p.getBasePositionAndOrientation(self.bodies[i])[0]
            if z < -0.02 or max(abs(x), abs(y)) > s.bin_size / 2:
                lost.append(self.names[i])
                self.remove(i)
        return lost[::-1]

    def outside_grasp_area(self) -> list[str]:
        """Objects of a pile or packed scene whose base rests outside the grasp area (still in the bin)."""
        s = self.config.scene
        if s.layout == "single":
            return []
        positions = self.object_positions()
        return [n for n, (x, y, _) in zip(self.names, positions, strict=True)
                if max(abs(x), abs(y)) > s.grasp_half_extent]

    def _make_gripper(self) -> FloatingGripper | ArmGripper:
        g = self.config
        if self.robot_urdf is None:
            return FloatingGripper(self.p, g.gripper, g.motion, g.physics.time_step, self.step)
        from hybridgrasp.sim.arm import ArmGripper

        return ArmGripper(self.p, self.robot_urdf, g.gripper, g.motion, g.arm, g.physics.time_step, self.step)

    def render(self, rng: np.random.Generator | None = None) -> Frame:
        """Depth (float32 metres) and segmentation from the top-down camera; the gripper (or the arm) is parked out
        of its view."""
        cam = self.camera
        w, h = cam.intrinsics.width, cam.intrinsics.height
        _, _, _, zbuf, seg = self.p.getCameraImage(
            w, h, cam.view_matrix(), cam.projection_matrix(), renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        depth = cam.linearize(np.reshape(zbuf, (h, w)))
        noise = self.config.scene.depth_noise
        sensor = noise.sensor != "none" and rng is not None
        if self.config.scene.view.enabled:  # another camera's view, reprojected: holes (NaN) where it saw nothing
            from hybridgrasp.sim.views import reproject

            view = self.view
            seen = self.render_view(view)
            depth = reproject(self._sense(seen, view.intrinsics.fx, rng) if sensor else seen, view, cam)
        elif sensor:
            depth = self._sense(depth, cam.intrinsics.fx, rng)
        seg = np.reshape(seg, (h, w)).astype(np.int64)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        index = np.full((h, w), BACKGROUND, dtype=np.int32)
        for i, b in enumerate(self.bodies):
            index[body == b] = i
        if noise.gaussian and rng is not None:
            holes = np.isnan(depth)
            depth = np.where(holes, np.nan, self._add_noise(np.where(holes, cam.far, depth), rng)).astype(np.float32)
        return Frame(depth=depth, segmentation=index)

    @property
    def view(self):
        """The configured camera (``scene.view``) as a ``views.CameraModel``."""
        from hybridgrasp.sim.views import CameraModel

        v = self.config.scene.view
        return CameraModel.looking_at(CameraIntrinsics.from_fov(v.width, v.height, v.fov_deg), v.position, v.target)

    def render_view(self, view, near: float = 0.1, far: float = 3.0) -> np.ndarray:
        """Depth (float32 metres along its optical axis, NaN where nothing is closer than ``far``) of the scene as
        the camera ``view`` (a ``views.CameraModel``, without distortion) sees it."""
        k = view.intrinsics
        lens = Camera(k, tuple(view.pose[:3, 3]), near, far)  # its projection and depth scale
        _, _, _, zbuf, _ = self.p.getCameraImage(k.width, k.height, view.view_matrix(), lens.projection_matrix(),
                                                 renderer=pb.ER_TINY_RENDERER)
        depth = lens.linearize(np.reshape(zbuf, (k.height, k.width)))
        return np.where(depth < far * 0.999, depth, np.nan).astype(np.float32)

    def _sense(self, depth: np.ndarray, fx: float, rng: np.random.Generator) -> np.ndarray:
        from hybridgrasp.sim import sensor

        return {"kinect": sensor.kinect}[self.config.scene.depth_noise.sensor](depth, fx, rng)

    def _add_noise(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        n = self.config.scene.depth_noise
        sigma = n.sigma_base + n.sigma_per_m2 * depth.astype(np.float64) ** 2
        noisy = depth + rng.standard_normal(depth.shape) * sigma
        if n.dropout > 0:
            noisy[rng.random(depth.shape) < n.dropout] = self.camera.far
        return np.clip(noisy, self.camera.near, self.camera.far).astype(np.float32)

    def surface_height(self, depth: np.ndarray, grasp: Grasp) -> tuple[np.ndarray, float]:
        """World point under the grasp pixel and the highest surface within the jaws' reach around it."""
        cam = self.camera
        point = cam.pixel_to_world(grasp.u, grasp.v, float(depth[grasp.v, grasp.u]))
        reach = self.config.gripper.max_opening / 2 + self.config.gripper.finger_thickness
        r = int(math.ceil(reach / cam.metres_per_pixel(float(depth[grasp.v, grasp.u]))))
        h, w = depth.shape
        patch = depth[max(0, grasp.v - r): min(h, grasp.v + r + 1), max(0, grasp.u - r): min(w, grasp.u + r + 1)]
        top = cam.position[2] - float(patch.min())
        return point, top

    def execute(self, grasp: Grasp, depth: np.ndarray) -> GraspOutcome:
        """Run the planar grasp of section 3 on the current scene and judge it; the gripper parks after."""
        grasp.check_inside(depth.shape)
        if self._saved is not None:  # start where the probes started, then let the scene move on for real
            self.p.restoreState(stateId=self._saved[0])
            self._forget_probes()
        return self._run(grasp, depth)

    def probe(self, grasp: Grasp, depth: np.ndarray) -> GraspOutcome:
        """What ``execute`` would give, with the bin put back afterwards (PyBullet's saved state): a privileged
        planner's look-ahead. Each probe, and the real grasp after them, starts from the same restored state,
        so the outcome a probe foresees is the one the grasp gets, to the solver's warm start."""
        grasp.check_inside(depth.shape)
        if self._saved is None:
            self._saved = (self.p.saveState(), self._steps)
        state, steps = self._saved
        self.p.restoreState(stateId=state)
        outcome = self._run(grasp, depth)
        self.p.restoreState(stateId=state)
        self._steps = steps
        return outcome

    def _run(self, grasp: Grasp, depth: np.ndarray) -> GraspOutcome:
        m, grip = self.config.motion, self.gripper
        point, top = self.surface_height(depth, grasp)
        x, y, surface = (float(c) for c in point)
        yaw = world_yaw(grasp.angle)
        target = max(surface - m.grasp_depth, m.floor_clearance)
        start = max(top + m.approach_clearance, target + 0.01)
        failure = grip.approach(x, y, start, yaw, target, self._static | set(self.bodies))
        if failure is not None:
            grip.park()
            return GraspOutcome(False, failure, (x, y, target), yaw, None, None)
        descent = grip.descend(x, y, yaw, target)
        grip.close()
        touched = grip.touching() & set(self.bodies)
        lifted = None
        if touched:  # with nothing between the jaws the lift cannot succeed: skip it
            grip.lift(x, y, yaw)
            lifted = self._hold()
        outcome = self._judge(lifted, touched, descent, (x, y, descent.height), yaw)
        grip.park()
        return outcome

    def _hold(self) -> int | None:
        """Hold the lift; the index of the object that stayed above the success height throughout, if any."""
        m, dt = self.config.motion, self.config.physics.time_step
        up = set(range(len(self.bodies)))
        steps = int(math.ceil(m.hold_time / dt))
        for i in range(steps):
            self.step()
            if i % 6 == 5 or i == steps - 1:
                up = {k for k in up if self.p.getAABB(self.bodies[k])[0][2] > m.success_height}
                if not up:
                    return None
        return min(up)

    def _judge(self, lifted, touched, descent, tcp, yaw) -> GraspOutcome:
        tcp = tuple(float(c) for c in tcp)
        if lifted is not None:
            return GraspOutcome(True, None, tcp, yaw, self.names[lifted], descent.height)
        touched_names = [self.names[self.bodies.index(b)] for b in sorted(touched)]
        name = touched_names[0] if touched_names else None
        if descent.contact_body in self._static:
            reason = Failure.COLLIDED
        elif touched_names:
            reason = Failure.SLIPPED
        else:
            reason = Failure.MISSED
        contact = descent.height if descent.contact_body is not None else None
        return GraspOutcome(False, reason, tcp, yaw, name, contact)

    def remove(self, index: int) -> None:
        """Take a (grasped) object out of the bin."""
        self._forget_probes()
        self.p.removeBody(self.bodies.pop(index))
        self.names.pop(index)

    def object_positions(self) -> list[tuple[float, float, float]]:
        return [tuple(self.p.getBasePositionAndOrientation(b)[0]) for b in self.bodies]
