import numpy as np
import pytest

from hybridgrasp.sim import Grasp, SimConfig
from hybridgrasp.sim.gripper import LEFT, RIGHT
from hybridgrasp.sim.objects import ObjectSet
from hybridgrasp.sim.world import BinWorld


@pytest.fixture
def world():
    w = BinWorld(SimConfig(), ObjectSet("none", ()))
    w.reset(np.random.default_rng(0), ())
    yield w
    w.close()


def pad_gap(world: BinWorld) -> float:
    """Distance between the two pads' inner faces, measured from the simulated links."""
    left = np.array(world.p.getLinkState(world.gripper.body, LEFT)[4])
    right = np.array(world.p.getLinkState(world.gripper.body, RIGHT)[4])
    return float(np.linalg.norm(left - right))


def add_box(world: BinWorld, half: tuple[float, float, float], xy=(0.0, 0.0), mass=0.0) -> int:
    p = world.p
    body = p.createMultiBody(mass, p.createCollisionShape(p.GEOM_BOX, halfExtents=half),
                             p.createVisualShape(p.GEOM_BOX, halfExtents=half), [xy[0], xy[1], half[2]])
    world.bodies.append(body)
    world.names.append(f"box{len(world.bodies)}")
    return body


def test_jaws_open_at_least_85_mm(world):
    world.gripper.teleport(0, 0, 0.3, 0.0, world.config.gripper.max_opening / 2)
    assert pad_gap(world) >= 0.085 - 1e-6


def test_guarded_descent_stops_at_contact(world):
    add_box(world, (0.08, 0.08, 0.03))  # wider than the jaws: the fingers land on its top
    world.gripper.teleport(0, 0, 0.15, 0.0, 0.0425)
    result = world.gripper.descend(0, 0, 0.0, 0.01)
    assert result.contact_body == world.bodies[0]
    assert result.height == pytest.approx(0.06, abs=0.002)


def test_descent_between_the_jaws_is_not_stopped_by_a_near_miss(world):
    add_box(world, (0.0395, 0.02, 0.02))  # 79 mm wide: 3 mm clear of each open jaw, below the palm
    world.gripper.teleport(0, 0, 0.15, 0.0, 0.0425)
    result = world.gripper.descend(0, 0, 0.0, 0.01)
    assert result.contact_body is None
    assert result.height == pytest.approx(0.01, abs=0.001)


def test_grasp_never_aims_into_the_floor(world):
    depth = world.render().depth
    outcome = world.execute(Grasp(64, 63, 0.0), depth)  # bare floor
    assert not outcome.success and outcome.failure.value == "missed"
    assert outcome.position[2] >= world.config.motion.floor_clearance - 1e-3


def test_box_between_the_jaws_is_lifted_and_held(world):
    add_box(world, (0.02, 0.03, 0.025), mass=0.1)
    for _ in range(60):
        world.step()
    frame = world.render()
    outcome = world.execute(Grasp(64, 63, 0.0), frame.depth)
    assert outcome.success and outcome.object_name == "box1"


def test_box_too_wide_for_the_jaws_is_not_lifted(world):
    add_box(world, (0.06, 0.06, 0.025), mass=0.1)
    for _ in range(60):
        world.step()
    outcome = world.execute(Grasp(64, 63, 0.0), world.render().depth)
    assert not outcome.success
