"""Contract tests over every registered planner, and the reference planners' success on a CI-sized sample."""

import math

import numpy as np
import pytest

from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import _BUILTIN, GraspPlan, PlannerContext, Probing, make_planner, planner_names
from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig


@pytest.fixture(scope="module")
def scene():
    env = GraspEnv("builtin", SimConfig(scene=SceneConfig(image_size=64)))
    depth, info = env.reset(seed=4)
    yield env, depth, info
    env.close()


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """An untrained checkpoint for each learned planner (the contract does not depend on training)."""
    from hybridgrasp.policies import equi, ggcnn, hac, hpg
    from hybridgrasp.policies.checkpoint import save_weights

    root = tmp_path_factory.mktemp("ckpt")
    save_weights(root / "ggcnn", ggcnn.GGCNN(4).state_dict(), {"architecture": ggcnn.ARCHITECTURE, "channels": 4})
    save_weights(root / "hpg", hpg.HybridActor().state_dict(), {"architecture": hpg.ARCHITECTURE, "sigma": 0.1})
    save_weights(root / "hac", hac.HybridCritic().state_dict(), {"architecture": hac.ARCHITECTURE})
    tiny = equi.EquiModel(equi.EquiNetConfig(pixel_widths=(2, 2), angle_widths=(2,), crop=16))
    save_weights(root / "equi", tiny.state_dict(), equi.model_config(tiny))
    return {"equi": root / "equi", "ggcnn": root / "ggcnn", "hpg": root / "hpg", "vpg": root / "hpg",
            "hpg-explore": root / "hpg", "hac": root / "hac", "dagger": root / "hpg"}


def make(name, scene, checkpoints, sample=False):
    """The planner as a rollout makes it: a probing planner gets the environment's probe."""
    env = scene[0]
    planner = make_planner(name, PlannerContext(env.camera, env.config.gripper, checkpoints.get(name), sample=sample))
    if isinstance(planner, Probing):
        planner.bind_probe(env.probe)
    return planner


BUILT_IN = [n for n in planner_names(internal=True) if n in _BUILTIN]
"""The package's planners (an experiment's tests, collected in the same run, may register their own)."""
MAPLESS = {"random", "oracle", "highest", "search"}
"""The planners whose plans carry no maps (a draw, the segmentation, the highest point, probes)."""


@pytest.mark.parametrize("name", BUILT_IN)
def test_every_planner_returns_a_valid_plan(scene, checkpoints, name):
    """A grasp inside the image with a jaw angle in range; every planner with maps gives both, normalised, and a
    greedy one grasps at its map's best pixel with its map's angle there (what --avoid-retries relies on)."""
    env, depth, info = scene
    planner = make(name, scene, checkpoints)
    plan = planner.plan(depth, np.random.default_rng(0), segmentation=info["segmentation"])
    assert isinstance(plan, GraspPlan)
    plan.grasp.check_inside(depth.shape)
    assert -math.pi / 2 <= plan.grasp.angle <= math.pi / 2
    if name in MAPLESS:
        return
    probability, angle = plan.position_probability, plan.angle
    assert probability is not None and angle is not None, f"{name} gave no maps"
    assert probability.shape == angle.shape == depth.shape
    assert probability.sum() == pytest.approx(1.0, abs=1e-4) and (probability >= 0).all()
    at = plan.grasp.index(depth.shape[1])
    if not plan.sampled and plan.source == "policy" and probability.reshape(-1)[at] > 0:
        assert probability.reshape(-1)[at] == pytest.approx(probability.max()), name
        assert float(angle.reshape(-1)[at]) == pytest.approx(plan.grasp.angle, abs=1e-6), name


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILT_IN)
def test_every_planner_fills_holes_and_rejects_bad_depth(scene, checkpoints, name):
    """NaN is a hole (nothing seen), filled before planning: the plan is the one on the filled image. inf, an
    image of holes alone, another shape or dtype are refused."""
    from hybridgrasp.sim.views import fill_holes

    env, depth, info = scene
    planner = make(name, scene, checkpoints)
    rng = np.random.default_rng(0)
    holed = depth.copy()
    holed[20:24, 30:33] = np.nan
    filled = fill_holes(holed)
    assert np.isfinite(filled).all() and np.array_equal(filled[~np.isnan(holed)], depth[~np.isnan(holed)])
    assert np.abs(filled[20:24, 30:33] - depth[20:24, 30:33]).max() < 0.05  # from the surroundings
    a = planner.plan(holed, np.random.default_rng(1), segmentation=info["segmentation"])
    b = planner.plan(filled, np.random.default_rng(1), segmentation=info["segmentation"])
    assert a.grasp == b.grasp
    bad = depth.copy()
    bad[3, 3] = np.inf
    with pytest.raises(ValueError, match="finite"):
        planner.plan(bad, rng, segmentation=info["segmentation"])
    with pytest.raises(ValueError, match="no measurement"):
        planner.plan(np.full_like(depth, np.nan), rng, segmentation=info["segmentation"])
    with pytest.raises(ValueError, match="shape"):
        planner.plan(depth[:10], rng, segmentation=info["segmentation"])
    with pytest.raises(ValueError, match="float32"):
        planner.plan(depth.astype(np.float64), rng, segmentation=info["segmentation"])


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILT_IN)
def test_every_planner_is_deterministic_given_its_rng(scene, checkpoints, name):
    env, depth, info = scene
    planner = make(name, scene, checkpoints)
    a = planner.plan(depth, np.random.default_rng(7), segmentation=info["segmentation"])
    b = planner.plan(depth, np.random.default_rng(7), segmentation=info["segmentation"])
    assert a.grasp == b.grasp


@pytest.mark.parametrize("name", ["random", "hpg", "vpg", "ggcnn"])
def test_sampling_planners_repeat_their_draws_and_only_those(scene, checkpoints, name):
    """A planner that samples (random, and the learned ones with sample=True) gives the same grasp for the
    same rng seed and, over a few seeds, different grasps: the seed is what it draws from, not a constant."""
    env, depth, info = scene
    context = PlannerContext(env.camera, env.config.gripper, checkpoints.get(name), sample=True)
    planner = make_planner(name, context)

    def grasps(seeds):
        return [planner.plan(depth, np.random.default_rng(s), segmentation=info["segmentation"]).grasp for s in seeds]

    assert grasps(range(6)) == grasps(range(6))
    assert len(set(grasps(range(6)))) > 1


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILT_IN)
def test_the_list_of_sampling_planners_is_the_planners_that_read_sample(scene, checkpoints, name):
    """policies.base.SAMPLING_PLANNERS is kept by hand (it is checked before any planner's module loads): a
    planner on it plans otherwise with sample=True for some seed, one off it the same grasp for every seed."""
    from hybridgrasp.policies.base import SAMPLING_PLANNERS

    env, depth, info = scene

    def grasps(sample):
        planner = make(name, scene, checkpoints, sample)
        return [planner.plan(depth, np.random.default_rng(s), segmentation=info["segmentation"]).grasp
                for s in range(6)]

    assert (grasps(True) != grasps(False)) == (name in SAMPLING_PLANNERS)


def test_unknown_planner_is_a_user_error(scene):
    env, _, _ = scene
    with pytest.raises(UserError, match="unknown policy"):
        make_planner("telepathy", PlannerContext(env.camera, env.config.gripper))


def test_oracle_needs_the_segmentation(scene):
    env, depth, _ = scene
    oracle = make_planner("oracle", PlannerContext(env.camera, env.config.gripper))
    with pytest.raises(ValueError, match="segmentation"):
        oracle.plan(depth, np.random.default_rng(0))


def success_rate(policy: str, objects: str, episodes: int) -> float:
    spec = RolloutSpec(policy, objects, SimConfig(), seed=123, keep_images=False)
    records = list(run_episodes(spec, list(range(episodes))))
    return sum(r.successes for r in records) / episodes


@pytest.mark.slow
def test_oracle_grasps_most_objects(objects):
    # The full bar (>= 85 % over >= 200 trials) is checked by `hybridgrasp bench sim --policy oracle`;
    # 40 trials at a true rate of 0.85 fall below 0.7 with probability under 1 %.
    assert success_rate("oracle", objects, 40) >= 0.7


@pytest.mark.slow
def test_random_rarely_succeeds(objects):
    assert success_rate("random", objects, 40) <= 0.15


def test_highest_point_grasps_the_top_across_its_long_axis(scene):
    """A 2 cm floor bump and a 6 cm tall bar lying along u: the grasp is on the bar, the jaws across it (90
    degrees from u), whatever the lower bump; a single high pixel (noise) does not win."""
    env = scene[0]
    h, w = env.camera.shape
    depth = np.full((h, w), 0.625, np.float32)
    depth[10:16, 10:16] = 0.605
    depth[40:44, 20:50] = 0.565
    depth[5, 60] = 0.40  # one noisy pixel, nearer than anything
    plan = make_planner("highest", PlannerContext(env.camera, env.config.gripper)).plan(depth, np.random.default_rng(0))
    assert 40 <= plan.grasp.v < 44 and 20 <= plan.grasp.u < 50
    assert abs(abs(plan.grasp.angle) - math.pi / 2) < math.radians(5)


def test_the_clutter_oracle_takes_the_object_on_top_not_the_largest():
    """Two objects: a large one partly under a small one lying on it. The oracle picks the small one (its edge
    borders nothing higher); with the small one gone it picks the large one."""
    from hybridgrasp.policies.reference import occluded_fraction
    from hybridgrasp.sim.world import make_camera

    camera = make_camera(SimConfig())
    depth = np.full((128, 128), 0.62, np.float32)
    seg = np.full((128, 128), -1, np.int32)
    depth[30:90, 30:90], seg[30:90, 30:90] = 0.58, 0  # large, low
    depth[50:70, 80:100], seg[50:70, 80:100] = 0.54, 1  # small, lying over the large one's right edge
    assert occluded_fraction(seg, depth, 1) == 0.0 < occluded_fraction(seg, depth, 0)
    oracle = make_planner("oracle", PlannerContext(camera, SimConfig().gripper))
    plan = oracle.plan(depth, np.random.default_rng(0), segmentation=seg)
    assert seg[plan.grasp.v, plan.grasp.u] == 1
    seg[seg == 1], depth[50:70, 80:100] = -1, 0.62
    seg[50:70, 80:90], depth[50:70, 80:90] = 0, 0.58
    plan = oracle.plan(depth, np.random.default_rng(0), segmentation=seg)
    assert seg[plan.grasp.v, plan.grasp.u] == 0
