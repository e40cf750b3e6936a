"""H-PG's failure memory (--memory): the mask it is shown, who hands it the round's last failed grasp (the
rollout online, the logged rows offline), and a CI-sized memory run whose checkpoint plans with it."""

import numpy as np
import pytest
import torch

from hybridgrasp.policies.base import PlannerContext, make_planner, register
from hybridgrasp.policies.heuristic import HeuristicPlanner
from hybridgrasp.policies.hpg import FailureMemory, HybridActor, load_actor
from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.sim.grasp import Grasp
from hybridgrasp.sim.world import make_camera
from hybridgrasp.train.hpg import Batch, previous_failures, train_pg
from hybridgrasp.train.recipes import TrainHPGConfig

PILE = SimConfig(scene=SceneConfig(image_size=32, layout="pile", num_objects=3))


def test_the_memory_mask_is_the_failed_grasps_whole_jaw_footprint():
    sim = SimConfig(scene=SceneConfig(image_size=64))
    camera, gripper = make_camera(sim), sim.gripper
    memory = FailureMemory(camera, gripper)
    depth = np.full((64, 64), 0.6, np.float32)
    assert not memory.mask(depth, None).any()
    across = memory.mask(depth, Grasp(20, 30, 0.0))  # jaws closing along the image's u axis
    along = memory.mask(depth, Grasp(20, 30, np.pi / 2))
    assert across.dtype == np.float32 and set(np.unique(across)) == {0.0, 1.0} and across[30, 20] == 1
    rows, cols = np.nonzero(across)
    span = gripper.max_opening / camera.metres_per_pixel(0.6)  # the full jaw span, in pixels
    assert cols.max() - cols.min() + 1 == pytest.approx(span, abs=1.5) and rows.max() - rows.min() < span / 2
    assert along.sum() == pytest.approx(across.sum(), rel=0.2)
    rows, cols = np.nonzero(along)
    assert rows.max() - rows.min() + 1 == pytest.approx(span, abs=1.5)
    batch = memory.masks(np.stack([depth, depth]), np.array([30 * 64 + 20, -1]), np.array([0.0, 0.7]))
    assert np.array_equal(batch[0], across) and not batch[1].any()


def test_a_memory_actor_reads_the_mask_and_a_plain_one_has_no_such_input():
    torch.manual_seed(0)
    actor = HybridActor(memory=True).eval()
    assert actor.encoder.down[0][0].in_channels == 2 and HybridActor().encoder.down[0][0].in_channels == 1
    depth = torch.randn(1, 1, 32, 32) * 0.01
    mask = torch.zeros(1, 32, 32)
    mask[0, 10:14, 5:20] = 1
    with torch.no_grad():
        none, zeros, masked = actor(depth)[0], actor(depth, torch.zeros(1, 32, 32))[0], actor(depth, mask)[0]
    assert torch.equal(none, zeros) and not torch.allclose(none, masked)


def test_logged_rows_get_their_previous_attempt_where_it_failed():
    # two sources, their episodes numbered alike, rows out of order as a dataset's shards may hold them
    source = np.array(["a", "a", "b", "a", "b", "a", "b"])
    episode = np.array([0, 0, 0, 0, 0, 1, 0])
    step = np.array([1, 0, 0, 2, 1, 0, 2])
    reward = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0])
    pixel = np.array([11, 10, 20, 12, 21, 30, 22])
    angle = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    failed_pixel, failed_angle = previous_failures(source, episode, step, reward, pixel, angle)
    # a0: step 0 none, step 1 after failed 10, step 2 after failed 11; a1: none; b0: 0 succeeded, 1 failed
    assert failed_pixel.tolist() == [10, -1, -1, 11, -1, -1, 21]
    assert failed_angle.tolist() == [0.2, 0.0, 0.0, 0.1, 0.0, 0.0, 0.5]


_SEEN = []


@register("test-recording-heuristic")
def _recording(context: PlannerContext):
    class Recording(HeuristicPlanner):
        def plan(self, depth, rng, *, segmentation=None, failed=None):
            _SEEN.append(failed)
            return super().plan(depth, rng)

    return Recording(context)


def test_a_round_hands_the_planner_its_last_grasp_where_it_failed_and_batches_agree():
    from hybridgrasp.collect.rollout import Roller, RolloutSpec

    roller = Roller(RolloutSpec("test-recording-heuristic", "builtin", PILE, 5))
    episodes = [roller.run(e) for e in range(4)]
    roller.env.close()
    steps = [s for e in episodes for s in e.steps]
    expected = [p for e in episodes for p in [None, *(None if s.success else s.grasp for s in e.steps[:-1])]]
    assert _SEEN == expected and any(g is not None for g in expected)
    batch = Batch.of(episodes)
    assert batch.failed_pixel.tolist() == [-1 if g is None else g.index(32) for g in expected]
    assert batch.failed_angle.tolist() == [0.0 if g is None else g.angle for g in expected]
    assert len(steps) == len(batch.pixel)


@pytest.mark.slow
def test_a_memory_run_trains_offline_and_online_and_its_checkpoint_plans_with_the_mask(tmp_path):
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset

    collect(CollectConfig(out=tmp_path / "h.mcap", policy="heuristic", episodes=4, seed=3, progress=False, sim=PILE))
    build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "h.mcap",), out=tmp_path / "pg"))
    cfg = TrainHPGConfig(out=tmp_path / "m", recipe="ours", pretrain_batches=tmp_path / "pg", memory=True,
                         iterations=4, batch=2, switch_fraction=0.5, eval_every=2, eval_episodes=2,
                         checkpoint_every=1, progress=False, sim=PILE)
    result = train_pg(cfg, "hpg")
    assert result["done"] == 4
    model, config = load_actor(tmp_path / "m")
    assert config["memory"] is True and model.memory
    depth = np.full((32, 32), 0.6, np.float32)
    context = PlannerContext(make_camera(PILE), PILE.gripper, tmp_path / "m")
    planner = make_planner("hpg", context)
    probability, _ = planner.maps(depth)
    after, _ = planner.maps(depth, Grasp(16, 16, 0.0))
    assert probability.shape == (32, 32) and not np.allclose(probability, after)
    assert planner.plan(depth, np.random.default_rng(0), failed=Grasp(16, 16, 0.0)).grasp is not None
