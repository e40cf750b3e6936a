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
    scene, gripper, motion = SceneConfig(), GripperConfig(), MotionConfig()
    assert scene.image_size == 128 and scene.camera_height == pytest.approx(0.625)
    assert scene.grasp_half_extent == pytest.approx(0.15)
    assert gripper.max_opening >= 0.085
    assert 20.0 <= gripper.grip_force <= 235.0  # Robotiq 2F-85 datasheet range
    assert motion.lift_height >= 0.15
