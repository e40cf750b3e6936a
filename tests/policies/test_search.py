"""The simulator's probe (a grasp tried with the bin put back) and ``search``, the look-ahead planner built on it."""

import numpy as np
import pytest

from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerContext, make_planner
from hybridgrasp.policies.search import MAX_PROBES, ridge_peaks
from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig

PILE = SimConfig(scene=SceneConfig(image_size=64, layout="pile"))


def bodies(env):
    return [env.world.p.getBasePositionAndOrientation(b) for b in env.world.bodies]


def test_ridge_peaks_takes_the_best_pixels_a_radius_apart():
    score = np.zeros((10, 10))
    score[2, 2], score[2, 3], score[7, 8], score[5, 5] = 1.0, 0.9, 0.8, 0.0
    assert ridge_peaks(score, radius=2, count=5) == [(2, 2), (7, 8)]  # (2, 3) is within 2 of (2, 2)
    assert ridge_peaks(score, radius=0, count=2) == [(2, 2), (2, 3)]
    assert ridge_peaks(np.zeros((4, 4)), radius=1, count=3) == []


@pytest.fixture(scope="module")
def pile():
    env = GraspEnv("builtin", PILE)
    env.reset(seed=11)
    yield env
    env.close()


@pytest.mark.slow
def test_a_probe_puts_the_bin_back_and_foresees_the_grasp(pile):
    env = pile
    env.reset(seed=11)
    search = make_planner("search", PlannerContext(env.camera, env.config.gripper))
    depth, seg = env.frame.depth, env.frame.segmentation
    candidates = search.candidates(depth, seg)
    before, clock = bodies(env), env.world.sim_time
    outcomes = [env.probe(g) for g in candidates[:6]]
    assert bodies(env) == before and env.world.sim_time == clock  # every probe undone
    assert np.array_equal(env.render(), depth)
    assert any(o.success for o in outcomes) and not all(o.success for o in outcomes)
    k = next(i for i, o in enumerate(outcomes) if o.success)
    g = candidates[k]
    action = {"position": g.index(depth.shape[1]), "angle": np.array([g.angle], np.float32)}
    _, reward, _, _, info = env.step(action)
    assert reward == 1.0 and info["object"] == outcomes[k].object_name  # the grasp did what its probe foresaw


def test_search_proposes_the_heuristics_grasp_first_without_repeats(pile):
    env = pile
    env.reset(seed=11)
    search = make_planner("search", PlannerContext(env.camera, env.config.gripper))
    heuristic = make_planner("heuristic", PlannerContext(env.camera, env.config.gripper))
    depth, seg = env.frame.depth, env.frame.segmentation
    candidates = search.candidates(depth, seg)
    assert candidates[0] == heuristic.plan(depth, None).grasp
    assert len(set(candidates)) == len(candidates) <= MAX_PROBES
    assert len(candidates) > len(np.unique(seg[seg >= 0]))  # every visible object has grasps of its own
    with pytest.raises(ValueError, match="simulator"):  # unbound: no silent fallback to the heuristic
        search.plan(depth, np.random.default_rng(0), segmentation=seg)


@pytest.mark.slow
def test_search_executes_its_first_try_that_lifted_an_object_and_reports_its_tries(pile):
    env = pile
    for seed in (11, 12, 13):
        env.reset(seed=seed)
        search = make_planner("search", PlannerContext(env.camera, env.config.gripper))
        search.bind_probe(env.probe)
        depth, seg = env.frame.depth, env.frame.segmentation
        plan = search.plan(depth, np.random.default_rng(0), segmentation=seg)
        candidates = search.candidates(depth, seg)
        assert [t.grasp for t in plan.tried] == candidates[:len(plan.tried)]
        assert not any(t.success for t in plan.tried[:-1])
        if plan.tried[-1].success:
            assert plan.grasp == plan.tried[-1].grasp
        else:  # none lifted anything: the heuristic's grasp, every candidate tried
            assert plan.grasp == candidates[0] and len(plan.tried) == len(candidates)


@pytest.mark.slow
def test_dagger_executes_the_learners_grasp_and_records_searchs_probes_of_that_scene(pile, tmp_path):
    """The learner (an untrained H-PG actor) chooses the grasp; the probes are those ``search`` makes of the same
    image, the bin put back after each; the learner's maps come through as they were."""
    from hybridgrasp.policies import ggcnn, hpg
    from hybridgrasp.policies.checkpoint import save_weights

    env = pile
    save_weights(tmp_path / "hpg", hpg.HybridActor().state_dict(), {"architecture": hpg.ARCHITECTURE, "sigma": 0.1})
    context = PlannerContext(env.camera, env.config.gripper, tmp_path / "hpg")
    dagger, learner = make_planner("dagger", context), make_planner("hpg", context)
    search = make_planner("search", PlannerContext(env.camera, env.config.gripper))
    for planner in (dagger, search):
        planner.bind_probe(env.probe)
    for seed in (11, 12):
        env.reset(seed=seed)
        depth, seg = env.frame.depth, env.frame.segmentation
        before = bodies(env)
        plan = dagger.plan(depth, np.random.default_rng(0), segmentation=seg)
        own = learner.plan(depth, np.random.default_rng(0), segmentation=seg)
        assert bodies(env) == before
        assert plan.grasp == own.grasp and np.array_equal(plan.position_probability, own.position_probability)
        assert plan.tried and plan.tried == search.plan(depth, np.random.default_rng(0), segmentation=seg).tried
    save_weights(tmp_path / "gg", ggcnn.GGCNN(4).state_dict(), {"architecture": ggcnn.ARCHITECTURE, "channels": 4})
    on_ggcnn = make_planner("dagger", PlannerContext(env.camera, env.config.gripper, tmp_path / "gg"))
    assert on_ggcnn.learner.name == "ggcnn"
    with pytest.raises(UserError, match="--checkpoint"):
        make_planner("dagger", PlannerContext(env.camera, env.config.gripper))
    save_weights(tmp_path / "odd", {}, {"architecture": "mlp"})
    with pytest.raises(UserError, match="architecture 'mlp'"):
        make_planner("dagger", PlannerContext(env.camera, env.config.gripper, tmp_path / "odd"))


def rounds(policy, **kw):
    spec = RolloutSpec(policy, "builtin", PILE, seed=5, keep_images=False)
    return list(run_episodes(spec, list(range(6)), **kw))


@pytest.mark.slow
def test_search_clears_at_least_what_the_heuristic_does_and_repeats_itself_in_workers():
    """Its first candidate is the heuristic's grasp, so where that would succeed it is taken; a round with
    probes is as reproducible as any: the same records in one process and in two workers."""
    search, heuristic = rounds("search"), rounds("heuristic")
    cleared = [len(r.cleared) for r in search]
    assert sum(cleared) >= sum(len(r.cleared) for r in heuristic)
    assert sum(r.successes for r in search) / sum(len(r.steps) for r in search) >= 0.75
    again = rounds("search", workers=2)
    assert [(r.cleared, [s.grasp for s in r.steps]) for r in again] == [
        (r.cleared, [s.grasp for s in r.steps]) for r in search]
