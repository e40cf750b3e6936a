"""hpg-ridge grasps at H-PG's greedy pixel; its angle map is the heuristic's on the ridge pixels and H-PG's off
them, both checked pixel by pixel against the two planners run alone."""

import numpy as np
import pytest
import ridge  # noqa: F401  (registers hpg-ridge)

import hybridgrasp as hg
from hybridgrasp.policies import hpg
from hybridgrasp.policies.checkpoint import save_weights


def test_hpg_ridge_takes_hpgs_pixel_and_the_heuristics_jaw_line_where_it_has_a_ridge(tmp_path):
    save_weights(tmp_path / "hpg", hpg.HybridActor().state_dict(), {"architecture": hpg.ARCHITECTURE, "sigma": 0.1})
    env = hg.GraspEnv("builtin", config=hg.SimConfig(scene=hg.SceneConfig(layout="pile")))
    try:
        depth, _ = env.reset(seed=3)
        context = hg.PlannerContext(env.camera, env.config.gripper, tmp_path / "hpg")
        rng = np.random.default_rng(0)
        plan = hg.make_planner("hpg-ridge", context).plan(depth, rng)
        alone = hg.make_planner("hpg", context).plan(depth, rng)
        score, ridge_angles = hg.make_planner("heuristic", context).maps(depth)
    finally:
        env.close()
    on = score > 0
    assert on.any() and (~on).any()  # the scene has both kinds of pixel, so both branches are checked
    assert (plan.grasp.u, plan.grasp.v) == (alone.grasp.u, alone.grasp.v)
    np.testing.assert_array_equal(plan.position_probability, alone.position_probability)
    np.testing.assert_array_equal(plan.angle[on], ridge_angles[on])
    np.testing.assert_array_equal(plan.angle[~on], alone.angle[~on])
    assert plan.grasp.angle == pytest.approx(float(plan.angle[plan.grasp.v, plan.grasp.u]))
    assert "hpg-ridge" in hg.planner_names()  # registered by the experiment, for its CLI runs
