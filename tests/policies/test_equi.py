"""The equivariant learner's networks and planner: equivariance under exact turns, the direction in which Q(phi)
turns, the angle maths, crops at the border, export, and checkpoints of another shape."""

import math

import numpy as np
import pytest
import torch

from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerContext
from hybridgrasp.policies.checkpoint import save_weights
from hybridgrasp.policies.equi import (
    EquiModel,
    EquiNetConfig,
    EquiPlanner,
    boltzmann,
    crops,
    load_equi,
    model_config,
)
from hybridgrasp.policies.equi_nets import (
    ANGLE_GRID,
    HARMONICS,
    AngleNet,
    PixelNet,
    best_angle,
    e2cnn,
    fourier_grid,
    fourier_q,
)
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig

SMALL = EquiNetConfig(pixel_widths=(2, 4), angle_widths=(2, 2), crop=16)


def blob(phi: float, size: int = 32) -> np.ndarray:
    """A smooth ridge 5 cm high along the jaw direction phi (measured from +u towards +v)."""
    v, u = np.mgrid[0:size, 0:size] - (size - 1) / 2
    along, across = u * math.cos(phi) + v * math.sin(phi), -u * math.sin(phi) + v * math.cos(phi)
    return (0.05 * np.exp(-(along / 7) ** 2 - (across / 2.5) ** 2)).astype(np.float32)


@pytest.mark.slow
def test_q1_turns_with_the_image_under_quarter_turns():
    torch.manual_seed(0)
    net = PixelNet(8, (2, 4, 4)).eval()
    x = torch.randn(2, 1, 64, 64) * 0.02
    with torch.no_grad():
        out, turned = net(x), net(torch.rot90(x, 1, (-2, -1)))
    assert out.abs().max() > 1e-3
    assert torch.allclose(torch.rot90(out, 1, (-2, -1)), turned, atol=1e-5 * float(out.abs().max()) + 1e-7)


@pytest.mark.slow
def test_a_joint_map_turns_with_the_image_and_its_odd_harmonics_flip_under_a_quarter_turn():
    """The joint map (the two-stage action's ablation) gives every pixel a Q(phi): a quarter turn of the image
    moves each pixel's Q to the turned pixel and turns its jaw lines by 90 degrees, so harmonic m picks up
    (-1)^m there."""
    torch.manual_seed(0)
    net = PixelNet(8, (2, 4, 4), harmonics=True).eval()
    x = torch.randn(2, 1, 64, 64) * 0.02
    with torch.no_grad():
        out, turned = net(x), net(torch.rot90(x, 1, (-2, -1)))
    sign = torch.tensor([1.0] + [(-1.0) ** m for m in range(1, HARMONICS + 1) for _ in (0, 1)])[None, :, None, None]
    assert out.shape == (2, 1 + 2 * HARMONICS, 32, 32) and out[:, 1:].abs().max() > 1e-3
    assert torch.allclose(torch.rot90(out * sign, 1, (-2, -1)), turned, atol=1e-5 * float(out.abs().max()) + 1e-7)


def test_q2_is_invariant_to_a_half_turn_and_its_odd_harmonics_flip_under_a_quarter_turn():
    """A quarter turn of the crop turns every jaw line by 90 degrees: harmonic m of Q(phi) picks up (-1)^m."""
    torch.manual_seed(1)
    net = AngleNet(8, (2, 2)).eval()
    c = torch.randn(3, 1, 16, 16) * 0.02
    with torch.no_grad():
        a, quarter, half = net(c), net(torch.rot90(c, 1, (-2, -1))), net(torch.rot90(c, 2, (-2, -1)))
    sign = torch.tensor([1.0] + [(-1.0) ** m for m in range(1, HARMONICS + 1) for _ in (0, 1)])
    assert a[:, 1:].abs().max() > 1e-4
    assert torch.allclose(quarter, a * sign, atol=1e-6)
    assert torch.allclose(half, a, atol=1e-6)


def test_q2_turns_its_q_as_the_crop_turns_by_an_eighth():
    """The direction of the turn, which quarter turns cannot see: the pooled features of a ridge turned by +45
    degrees (in the image's angle convention) are nearer e2cnn's group element 7 than 1, and the harmonic head
    turns Q(phi) by exactly +45 degrees under element 7."""
    _, enn = e2cnn()
    for seed in range(3):
        torch.manual_seed(seed)
        net = AngleNet(8, (4, 8, 16)).eval()
        with torch.no_grad():
            def pooled(image, net=net):
                f = net.features(enn.GeometricTensor(torch.tensor(image)[None, None] * 20, net.input_type))
                return enn.GeometricTensor(f.tensor.mean(dim=(-1, -2), keepdim=True), f.type)

            base, turned = pooled(blob(0.3)), pooled(blob(0.3 + math.pi / 4))
            near = {g: float((base.transform(g).tensor - turned.tensor).abs().mean()) for g in (1, 7)}
            assert near[7] < 0.8 * near[1]
            coef = torch.cat([torch.zeros(1, 1), net._harmonics(base.tensor[:, :, 0, 0])], 1)
            coef7 = torch.cat([torch.zeros(1, 1), net._harmonics(base.transform(7).tensor[:, :, 0, 0])], 1)
            q, q7 = fourier_grid(coef, ANGLE_GRID)[0], fourier_grid(coef7, ANGLE_GRID)[0]
            assert q.abs().max() > 1e-4
            assert torch.allclose(q7, torch.roll(q, 90), atol=1e-5)  # 90 half-degree steps = 45 degrees


def test_fourier_q_and_best_angle_against_hand_computed_answers():
    coef = torch.zeros(2, 1 + 2 * HARMONICS)
    coef[0, 0], coef[0, 1], coef[0, 2] = 0.5, math.cos(2 * 0.4), math.sin(2 * 0.4)  # 0.5 + cos(2 (phi - 0.4))
    coef[1, 3], coef[1, 4] = math.cos(4 * -1.0), math.sin(4 * -1.0)  # cos(4 (phi + 1.0)): maxima at -1 and -1 + pi/2
    q = fourier_q(coef, torch.tensor([0.4, 0.0]))
    assert q[0].item() == pytest.approx(1.5, abs=1e-6)
    assert q[1].item() == pytest.approx(math.cos(4.0), abs=1e-6)
    phi, value = best_angle(coef)
    assert phi[0].item() == pytest.approx(0.4, abs=2e-4)  # off the half-degree grid: the Newton step finds it
    assert value[0].item() == pytest.approx(1.5, abs=1e-6)
    assert min(abs(phi[1].item() + 1.0), abs(phi[1].item() - (math.pi / 2 - 1.0))) < 2e-4
    # as many grid angles as rows is still a grid: every row on every angle, the diagonal the rows' own
    grid = fourier_grid(coef, torch.tensor([0.4, 0.0]))
    assert grid.shape == (2, 2) and torch.allclose(grid.diagonal(), q)
    assert grid[0, 1].item() == pytest.approx(0.5 + math.cos(0.8), abs=1e-6)
    with pytest.raises(ValueError, match="one angle per row"):
        fourier_q(coef, ANGLE_GRID)


def test_crops_are_centred_and_padded_at_the_border():
    x = torch.arange(100, dtype=torch.float32).reshape(1, 1, 10, 10)
    inside = crops(x, torch.tensor([5]), torch.tensor([4]), 4)[0, 0]
    assert torch.equal(inside, x[0, 0, 2:6, 3:7])
    corner = crops(x, torch.tensor([0]), torch.tensor([0]), 4)[0, 0]
    assert torch.equal(corner[2:, 2:], x[0, 0, :2, :2])
    assert torch.equal(corner[0], torch.tensor([0.0, 0.0, 0.0, 1.0]))  # the edge repeated, not zeros


def test_boltzmann_ignores_minus_infinity_and_sharpens_with_temperature():
    q = np.array([0.0, 1.0, -np.inf, 0.5])
    cold, warm = boltzmann(q, 0.01), boltzmann(q, 10.0)
    assert cold[2] == 0 and warm[2] == 0
    assert cold.sum() == pytest.approx(1.0) and cold[1] > 0.999
    assert warm[[0, 1, 3]] == pytest.approx(np.full(3, 1 / 3), abs=0.05)


@pytest.fixture(scope="module")
def pile():
    env = GraspEnv("random-train", SimConfig(scene=SceneConfig(layout="pile")))
    depth, info = env.reset(seed=3)
    yield env, depth
    env.close()


@pytest.mark.slow
def test_exported_planner_plans_as_the_e2cnn_model_and_only_on_candidates(pile, tmp_path):
    env, depth = pile
    torch.manual_seed(0)
    model = EquiModel(SMALL)
    save_weights(tmp_path, model.state_dict(), model_config(model))
    loaded, _ = load_equi(tmp_path)
    reference = EquiPlanner(PlannerContext(env.camera, env.config.gripper), model=loaded)
    exported = EquiPlanner(PlannerContext(env.camera, env.config.gripper, tmp_path))
    a, b = reference.plan(depth, np.random.default_rng(0)), exported.plan(depth, np.random.default_rng(0))
    assert (a.grasp.u, a.grasp.v) == (b.grasp.u, b.grasp.v)
    assert a.grasp.angle == pytest.approx(b.grasp.angle, abs=1e-3)
    assert np.allclose(a.position_probability, b.position_probability, atol=1e-6)
    height = env.camera.position[2] - depth
    assert height[b.grasp.v, b.grasp.u] >= 0.005
    assert (b.position_probability[height < 0.005] == 0).all()


def test_a_training_grasp_is_drawn_reproducibly_and_explores_uniformly_at_epsilon_one(pile):
    env, depth = pile
    planner = EquiPlanner(PlannerContext(env.camera, env.config.gripper), model=EquiModel(SMALL).eval())
    a = planner.act(depth, np.random.default_rng(5), epsilon=0.0, tau=0.01)
    b = planner.act(depth, np.random.default_rng(5), epsilon=0.0, tau=0.01)
    assert a.grasp == b.grasp and a.sampled
    explored = [planner.act(depth, np.random.default_rng(i), epsilon=1.0, tau=0.01) for i in range(20)]
    assert all(p.source == "explore" for p in explored)
    assert len({(p.grasp.u, p.grasp.v) for p in explored}) > 15


def test_checkpoints_of_another_shape_or_kind_are_one_line_errors(pile, tmp_path):
    env, _ = pile
    model = EquiModel(SMALL)
    save_weights(tmp_path / "other", model.state_dict(), {**model_config(model), "net": {**model_config(model)["net"],
                                                                                        "pixel_widths": [4, 4]}})
    with pytest.raises(UserError, match="another architecture"):
        load_equi(tmp_path / "other")
    save_weights(tmp_path / "group", model.state_dict(), {**model_config(model), "net": {"group": 6}})
    with pytest.raises(UserError, match="network shape"):
        load_equi(tmp_path / "group")
    save_weights(tmp_path / "ggcnn", model.state_dict(), {"architecture": "ggcnn"})
    with pytest.raises(UserError, match="not 'equi'"):
        EquiPlanner(PlannerContext(env.camera, env.config.gripper, tmp_path / "ggcnn"))


@pytest.mark.parametrize("k", [8, 16])  # 16: as many bins as the angle map's pixels
def test_with_angle_bins_every_angle_is_one_of_the_bins(pile, k):
    env, depth = pile
    net = EquiNetConfig(pixel_widths=(2, 4), angle_widths=(2, 2), crop=16, angle_bins=k)
    planner = EquiPlanner(PlannerContext(env.camera, env.config.gripper), model=EquiModel(net).eval())
    bins = np.arange(k) * math.pi / k - math.pi / 2
    plan = planner.plan(depth, np.random.default_rng(0))
    drawn = planner.act(depth, np.random.default_rng(1), epsilon=0.0, tau=0.01)
    for angle in (plan.grasp.angle, drawn.grasp.angle, *np.unique(plan.angle)):
        assert np.min(np.abs(bins - angle)) < 1e-6


@pytest.mark.slow
def test_a_joint_map_plans_at_its_best_pixel_with_that_pixels_best_angle(pile, tmp_path):
    """No q2: the pixel is the joint map's best (each pixel valued at its best angle), the angle the maximiser
    of that pixel's own Q(phi); a checkpoint says it is a joint map, and one without the key is two-stage."""
    env, depth = pile
    torch.manual_seed(2)
    model = EquiModel(EquiNetConfig(pixel_widths=(2, 4), crop=16, joint=True))
    assert model.angle is None
    save_weights(tmp_path, model.state_dict(), model_config(model))
    loaded, config = load_equi(tmp_path)
    assert config["net"]["joint"] is True and loaded.net.joint
    planner = EquiPlanner(PlannerContext(env.camera, env.config.gripper, tmp_path))
    plan = planner.plan(depth, np.random.default_rng(0))
    with torch.no_grad():
        coefficients = loaded.coefficient_map(preprocess(depth))[0]
        values = loaded.pixel_values(preprocess(depth))[0].numpy()
    g = plan.grasp
    values[env.camera.position[2] - depth < 0.005] = -np.inf
    assert values[g.v, g.u] == values.max()
    assert g.angle == pytest.approx(float(best_angle(coefficients[:, g.v, g.u][None])[0][0]), abs=1e-5)
    drawn = planner.act(depth, np.random.default_rng(1), epsilon=0.0, tau=0.01)
    assert drawn.sampled and np.abs(ANGLE_GRID.numpy() - drawn.grasp.angle).min() < 1e-6  # Boltzmann on the grid
    assert env.camera.position[2] - depth[drawn.grasp.v, drawn.grasp.u] >= 0.005
    assert not EquiNetConfig.from_json({k: v for k, v in model_config(EquiModel(SMALL))["net"].items()
                                        if k != "joint"}).joint


@pytest.mark.slow
def test_the_shipped_weights_plan_without_training_and_are_small(pile):
    """`--policy equi` alone reads the weights that come with the package (a `train equi` run at its default budget):
    under 10 MB, the architecture its config names, and a grasp on an object of a held-out pile."""
    from hybridgrasp.policies.base import make_planner, shipped_checkpoint

    env, depth = pile
    folder = shipped_checkpoint("equi")
    assert folder is not None and (folder / "model.safetensors").stat().st_size < 10 * 2 ** 20
    model, config = load_equi(folder)
    assert config["grasps"] == 2000 and model.net.group == 8  # `train equi`'s default budget
    plan = make_planner("equi", PlannerContext(env.camera, env.config.gripper)).plan(depth, np.random.default_rng(0))
    assert env.camera.position[2] - depth[plan.grasp.v, plan.grasp.u] > 0.01  # on an object, not the floor
