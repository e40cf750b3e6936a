"""Physical and scene parameters of the simulated bin, each default saying where it comes from."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from hybridgrasp.config import Validated, require_choice, require_int
from hybridgrasp.config import require_positive as _positive


@dataclass(frozen=True)
class GripperConfig(Validated):
    """A parallel-jaw gripper modelled on the Robotiq 2F-85 datasheet (stroke, force, speed, pads)."""

    max_opening: float = 0.085
    """Stroke in metres: the 2F-85 opens to 85 mm (datasheet), wide enough for the tennis ball and pear."""
    grip_force: float = 60.0
    """Closing force per finger in newtons; the 2F-85 grips with 20-235 N (datasheet), we use a low setting."""
    closing_speed: float = 0.150
    """Jaw closing speed in m/s (both jaws together); the 2F-85 closes at 20-150 mm/s (datasheet)."""
    finger_friction: float = 1.0
    """Lateral friction of the finger pads (silicone-like pads; not on the datasheet, a common rubber value)."""
    finger_spinning_friction: float = 0.002
    """Torsional friction of the pad contacts, so a pinched object does not spin freely about the jaw axis."""
    finger_length: float = 0.047
    """Pad-to-palm finger length in metres (2F-85 drawing: about 47 mm of finger below the palm)."""
    finger_width: float = 0.022
    """Pad width across the jaw line in metres (2F-85 pads are 22 mm wide)."""
    finger_thickness: float = 0.010
    """Pad thickness along the closing direction in metres."""
    palm_height: float = 0.06
    """Height of the gripper body above the fingers in metres."""
    mass: float = 0.925
    """Gripper mass in kg (2F-85 datasheet: 925 g), split between palm and fingers."""

    def validate(self) -> None:
        for name in ("max_opening", "grip_force", "closing_speed", "finger_friction", "finger_length",
                     "finger_width", "finger_thickness", "palm_height", "mass"):
            _positive(name, getattr(self, name))


@dataclass(frozen=True)
class MotionConfig(Validated):
    """How a planar grasp is executed: approach, guarded descent, close, lift, hold."""

    approach_clearance: float = 0.05
    """Metres above the highest surface under the jaws where the descent starts."""
    grasp_depth: float = 0.03
    """How far below the grasped surface (from depth) the fingertips aim, in metres."""
    floor_clearance: float = 0.004
    """Fingertips never go closer than this to the bin floor, in metres."""
    descend_speed: float = 0.3
    """Guarded-descent speed in m/s."""
    lift_height: float = 0.20
    """Lift distance in metres (at least 15 cm, so that a held object is clear of the others)."""
    lift_speed: float = 0.3
    """Lift speed in m/s."""
    hold_time: float = 0.5
    """Seconds the lifted object must stay up to count as a success (paper: 'for a period of time')."""
    success_height: float = 0.06
    """The object's lowest point must stay this far above the bin floor through the hold, in metres."""
    close_timeout: float = 0.8
    """Longest time the jaws may take to close, in seconds."""

    def validate(self) -> None:
        for name in ("approach_clearance", "grasp_depth", "floor_clearance", "descend_speed", "lift_height",
                     "lift_speed", "hold_time", "success_height", "close_timeout"):
            _positive(name, getattr(self, name))
        if self.lift_height < 0.15:
            raise ValueError(f"lift_height must be at least 0.15 m, got {self.lift_height}")
        if self.success_height >= self.lift_height:
            raise ValueError("success_height must be below lift_height")


@dataclass(frozen=True)
class PhysicsConfig(Validated):
    """Solver settings; PyBullet's defaults unless noted."""

    time_step: float = 1.0 / 240.0
    """Simulation step in seconds (PyBullet's default 240 Hz)."""
    solver_iterations: int = 50
    """Constraint-solver iterations per step (PyBullet's default)."""
    solver_residual: float = 1e-7
    """The solver stops iterating once its residual is below this (PyBullet's default 1e-7)."""
    settle_max_time: float = 2.0
    """Longest time dropped objects are simulated while waiting for them to come to rest, in seconds."""
    rest_speed: float = 0.01
    """Objects count as at rest once every linear speed is below this (m/s) and spin below 10x this (rad/s)."""
    floor_friction: float = 0.5
    """Lateral friction of the bin floor and walls (PyBullet's default material)."""
    floor_rolling_friction: float = 0.01
    """Rolling resistance of the bin floor (c_rr of about 0.01, a rubber or felt ball on a hard surface); with
    PyBullet's default of 0 a dropped ball rolls for seconds, which a real bin does not see."""

    def validate(self) -> None:
        for name in ("time_step", "solver_iterations", "solver_residual", "settle_max_time", "rest_speed",
                     "floor_friction"):
            _positive(name, getattr(self, name))
        if self.floor_rolling_friction < 0:
            raise ValueError(f"floor_rolling_friction must be non-negative, got {self.floor_rolling_friction}")


@dataclass(frozen=True)
class DepthNoise(Validated):
    """Optional camera imperfection (off by default): a structured-light sensor's model, and/or Gaussian noise
    growing with depth plus dropped pixels."""

    sensor: str = "none"
    """none, or kinect: a Kinect-v1-class structured-light camera (docs/simulator.md, ``sim.sensor``): axial and
    lateral noise growing with range and surface angle (Nguyen et al. 2012), depth quantised by 1/8 px of
    disparity, nothing returned in the projector's shadow at depth edges or from steep surfaces (holes, which the
    planners fill). With --sim.scene.view, it acts in that camera, before the reprojection."""
    sigma_base: float = 0.0
    """Noise standard deviation at zero range, in metres."""
    sigma_per_m2: float = 0.0
    """Extra standard deviation per squared metre of range (structured-light sensors grow as z^2)."""
    dropout: float = 0.0
    """Fraction of pixels that read the far plane, as missing returns do."""

    def validate(self) -> None:
        from hybridgrasp.sim.sensor import SENSORS

        require_choice("sensor", self.sensor, SENSORS)
        if self.sigma_base < 0 or self.sigma_per_m2 < 0:
            raise ValueError("depth noise sigmas must be non-negative")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")

    @property
    def gaussian(self) -> bool:
        """Whether the Gaussian noise or the dropped pixels are on."""
        return self.sigma_base > 0 or self.sigma_per_m2 > 0 or self.dropout > 0

    @property
    def enabled(self) -> bool:
        return self.sensor != "none" or self.gaussian


@dataclass(frozen=True)
class ViewConfig(Validated):
    """Where the camera whose image the planners get stands. Unset (the default), it is the top-down camera itself,
    as it always was; set, the scene is rendered from there and reprojected into the top-down view
    (``sim.views.reproject``), NaN where that camera saw nothing, which the planners fill before planning."""

    position: tuple[float, float, float] | None = None
    """The camera's position in the bin frame (metres; origin at the floor's centre, z up); None: top-down."""
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The point it looks at."""
    width: int = 640
    """Its image width in pixels."""
    height: int = 480
    """Its image height in pixels."""
    fov_deg: float = 60.0
    """Its vertical field of view in degrees."""

    def validate(self) -> None:
        require_int("width", self.width, 16, 4096)
        require_int("height", self.height, 16, 4096)
        if not 1.0 < self.fov_deg < 170.0:
            raise ValueError(f"fov_deg must be in (1, 170), got {self.fov_deg}")
        if self.position is not None and any(not math.isfinite(c) for c in (*self.position, *self.target)):
            raise ValueError("view position and target must be finite")

    @property
    def enabled(self) -> bool:
        return self.position is not None


LAYOUTS = ("single", "pile", "packed")


@dataclass(frozen=True)
class SceneConfig(Validated):
    """The bin, the camera and what is dropped into it (paper section 5.1)."""

    image_size: int = 128
    """Depth image height and width in pixels (the paper's 128 x 128)."""
    camera_height: float = 0.625
    """Camera height above the table in metres (paper: 625 mm), looking straight down."""
    fov_deg: float = 43.0
    """Camera field of view in degrees; 43 degrees shows the bin floor to within 4 mm of the walls from 0.625 m,
    so the walls never appear in the image (a wall edge would look like a graspable ridge)."""
    near: float = 0.1
    """Near clipping plane in metres."""
    far: float = 1.0
    """Far clipping plane in metres."""
    bin_size: float = 0.50
    """Inside width of the square bin in metres."""
    bin_wall_height: float = 0.10
    """Height of the bin walls in metres."""
    grasp_margin: float = 0.10
    """The grasp area is the bin interior less this on each side (paper: 100 mm)."""
    layout: str = "single"
    """How objects enter the bin: single (each dropped from a random pose anywhere in the grasp area: the
    paper's Table 1), pile (dropped together into one heap, so they touch and overlap) or packed (placed upright,
    on their most stable face, at random yaw, side by side a few centimetres apart)."""
    num_objects: int | None = None
    """Objects per episode, N_obj (default: 1 for single, the paper's; 5 for pile and packed)."""
    max_steps: int | None = None
    """Grasp attempts per multi-object episode, T (default: 10 for single, 2 N for pile and packed)."""
    max_failures: int = 2
    """A pile or packed round ends after this many consecutive failed grasps (VGN's protocol: 2)."""
    drop_height: float = 0.15
    """Height above the floor from which objects are dropped, in metres."""
    depth_noise: DepthNoise = field(default_factory=DepthNoise)
    """Optional depth-noise model (off by default)."""
    view: ViewConfig = field(default_factory=ViewConfig)
    """Another camera's view, reprojected to the top-down one (off by default)."""

    def __post_init__(self) -> None:
        if self.num_objects is None:
            object.__setattr__(self, "num_objects", 1 if self.layout == "single" else 5)
        if self.max_steps is None and isinstance(self.num_objects, int):
            object.__setattr__(self, "max_steps", 10 if self.layout == "single" else 2 * self.num_objects)
        super().__post_init__()

    def validate(self) -> None:
        require_choice("layout", self.layout, LAYOUTS)
        require_int("max_failures", self.max_failures, 1)
        require_int("image_size", self.image_size, 16, 1024)
        for name in ("camera_height", "fov_deg", "near", "far", "bin_size", "bin_wall_height", "drop_height"):
            _positive(name, getattr(self, name))
        if not self.near < self.camera_height < self.far:
            raise ValueError("camera_height must lie between near and far")
        if not 0 <= self.grasp_margin < self.bin_size / 2:
            raise ValueError(f"grasp_margin must be in [0, bin_size/2), got {self.grasp_margin}")
        require_int("num_objects", self.num_objects, 1, 20)
        require_int("max_steps", self.max_steps, 1)

    @property
    def grasp_half_extent(self) -> float:
        """Half the side of the square grasp area, centred on the bin, in metres."""
        return self.bin_size / 2 - self.grasp_margin


@dataclass(frozen=True)
class ArmConfig(Validated):
    """Where the LR Mate 200iD stands and how it moves (``--robot lrmate200id``)."""

    base_x: float = -0.45
    """Base position on the table, in metres along x from the bin centre (the bin's -x wall is 0.26-0.27 m
    out). Measured: from -0.35 to -0.50 the whole 30 x 30 cm grasp area is reachable with the tool pointing
    down from the floor to above the lift; at -0.55 the far row is lost. -0.45 (the arm README's placement)
    keeps 5 cm of reach in hand and the base 8 cm clear of the wall (at -0.35 the base would touch it)."""
    base_height: float = 0.0
    """Base height above the table in metres (the arm stands on the table)."""
    speed_fraction: float = 0.5
    """Joint speeds as a fraction of the datasheet maxima (7.85-17.45 rad/s)."""
    ik_tolerance: float = 0.002
    """Largest TCP position error in metres an inverse-kinematics solution may have; farther is 'unreachable'."""

    def validate(self) -> None:
        if not 0.0 < self.speed_fraction <= 1.0:
            raise ValueError(f"arm speed_fraction must be in (0, 1], got {self.speed_fraction}")
        _positive("ik_tolerance", self.ik_tolerance)
        if self.base_height < 0:
            raise ValueError(f"arm base_height must be non-negative, got {self.base_height}")


ROBOTS = ("floating", "lrmate200id")


@dataclass(frozen=True)
class SimConfig(Validated):
    """Everything that defines one simulated grasp trial."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    robot: Annotated[str, tyro.conf.arg(name="robot", prefix_name=False, metavar="{floating,lrmate200id}")] = "floating"
    """What carries the gripper: 'floating' (a Cartesian gantry, fast, the default) or 'lrmate200id' (the
    paper's FANUC arm, read from --robot-dir)."""
    robot_dir: Annotated[Path | None, tyro.conf.arg(name="robot-dir", prefix_name=False)] = None
    """Folder with lrmate200id.urdf and its meshes (default: $HYBRIDGRASP_ROBOT_DIR), for --robot lrmate200id."""
    arm: ArmConfig = field(default_factory=ArmConfig)

    def validate(self) -> None:
        require_choice("robot", self.robot, ROBOTS)


def logged_sim(config: SimConfig) -> dict:
    """The config as logs and outputs record it: its JSON form, without the settings that are off and came later
    than the log format (an unset ``view``), so that a log of the same seeds is the same, message for message,
    whichever release wrote it."""
    from hybridgrasp.config import to_jsonable

    data = to_jsonable(config)
    if not config.scene.view.enabled:
        data["scene"].pop("view")
    return data


def sim_config_from_dict(data: dict) -> SimConfig:
    """Rebuild a SimConfig from its JSON form (as logged in /episode and written beside every output)."""
    try:
        scene = dict(data.get("scene", {}))
        noise = DepthNoise(**scene.pop("depth_noise", {}))
        view = dict(scene.pop("view", {}))
        for key in ("position", "target"):
            if view.get(key) is not None:
                view[key] = tuple(view[key])
        return SimConfig(scene=SceneConfig(**scene, depth_noise=noise, view=ViewConfig(**view)),
                         gripper=GripperConfig(**data.get("gripper", {})),
                         motion=MotionConfig(**data.get("motion", {})),
                         physics=PhysicsConfig(**data.get("physics", {})),
                         robot=data.get("robot", "floating"),
                         robot_dir=Path(data["robot_dir"]) if data.get("robot_dir") else None,
                         arm=ArmConfig(**data.get("arm", {})))
    except TypeError as exc:
        raise ValueError(f"simulator config has an unknown field: {exc}") from None
