import math

import pytest

from hybridgrasp.config import deferred_validation, validate_tree
from hybridgrasp.sim import DepthNoise, GripperConfig, MotionConfig, PhysicsConfig, SceneConfig, SimConfig


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: GripperConfig(grip_force=-1.0), "grip_force"),
        (lambda: GripperConfig(max_opening=math.nan), "max_opening"),
        (lambda: MotionConfig(lift_height=0.1), "lift_height"),
        (lambda: PhysicsConfig(time_step=0.0), "time_step"),
        (lambda: SceneConfig(image_size=8), "image_size"),
        (lambda: SceneConfig(num_objects=0), "num_objects"),
        (lambda: SceneConfig(grasp_margin=0.3), "grasp_margin"),
        (lambda: DepthNoise(dropout=1.5), "dropout"),
    ],
)
def test_bad_values_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_deferred_validation_then_tree_validation_finds_nested_error():
    with deferred_validation():
        config = SimConfig(gripper=GripperConfig(grip_force=-5.0))
    with pytest.raises(ValueError, match="grip_force"):
        validate_tree(config)


def test_defaults_follow_the_paper_and_the_datasheet():
    """The values docs/simulator.md gives, exactly: a change to any is a change to every benchmark."""
    scene, gripper, motion = SceneConfig(), GripperConfig(), MotionConfig()
    assert (scene.image_size, scene.camera_height, scene.fov_deg, scene.bin_size) == (128, 0.625, 43.0, 0.50)
    assert scene.grasp_half_extent == pytest.approx(0.15)
    assert (gripper.max_opening, gripper.grip_force, gripper.closing_speed) == (0.085, 60.0, 0.150)  # Robotiq 2F-85
    assert (motion.lift_height, motion.success_height, motion.hold_time) == (0.20, 0.06, 0.5)
    # the camera sees the bin edge to edge at the floor: 2 h tan(fov / 2) within 2 cm of the bin's side
    import math

    assert abs(2 * scene.camera_height * math.tan(math.radians(scene.fov_deg) / 2) - scene.bin_size) < 0.02
