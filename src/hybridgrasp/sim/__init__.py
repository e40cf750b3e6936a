"""The simulated bin: scene, camera, gripper and the Gymnasium environment."""

from hybridgrasp.sim.camera import Camera, CameraIntrinsics
from hybridgrasp.sim.config import (
    ArmConfig,
    DepthNoise,
    GripperConfig,
    MotionConfig,
    PhysicsConfig,
    SceneConfig,
    SimConfig,
)
from hybridgrasp.sim.env import GraspEnv
from hybridgrasp.sim.grasp import Failure, Grasp, GraspOutcome
from hybridgrasp.sim.objects import ObjectSet, ObjectSpec, load_object_set

__all__ = ["ArmConfig", "Camera", "CameraIntrinsics", "DepthNoise", "Failure", "Grasp", "GraspEnv", "GraspOutcome",
           "GripperConfig", "MotionConfig", "ObjectSet", "ObjectSpec", "PhysicsConfig", "SceneConfig",
           "SimConfig", "load_object_set"]


def _register() -> None:
    import gymnasium

    if "hybridgrasp/Grasp-v0" not in gymnasium.registry:
        gymnasium.register(id="hybridgrasp/Grasp-v0", entry_point="hybridgrasp.sim.env:GraspEnv")


_register()
