"""GGCNN end to end at CI size: train, save, resume, load as a planner, and the bad-checkpoint errors."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.datasets.ggcnn import MAPS, GGCNNDatasetConfig, SparseTargets, build_ggcnn_dataset, read_ggcnn_split
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerContext, make_planner
from hybridgrasp.policies.ggcnn import GGCNN, angle_from_maps
from hybridgrasp.sim import GraspEnv, SceneConfig, SimConfig
from hybridgrasp.train.ggcnn import TrainGGCNNConfig, augment, train_ggcnn

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("gg")
    collect(CollectConfig(out=root / "o.mcap", policy="oracle", episodes=16, seed=2, progress=False, sim=SMALL))
    card = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(root / "o.mcap",), out=root / "data", val_fraction=0.3))
    assert card["split"]["val"] > 0 and card["split"]["train"] > 0  # fixed by the scene seeds
    return root / "data"


def config(data, out, epochs):
    return TrainGGCNNConfig(data=data, out=out, epochs=epochs, batch=4, channels=4, progress=False)


def test_network_outputs_four_maps_at_input_size():
    out = GGCNN(4)(torch.zeros(2, 1, 48, 40))
    assert out.shape == (2, 4, 48, 40)


def test_angle_from_maps_inverts_the_encoding():
    phi = np.array([-1.2, -0.3, 0.0, 0.7, 1.5])
    assert np.allclose(angle_from_maps(np.cos(2 * phi), np.sin(2 * phi)), phi, atol=1e-6)


def test_augmentation_keeps_the_angle_encoding_consistent():
    rng = np.random.default_rng(3)
    phi = 0.4
    targets = torch.zeros(1, 4, 8, 8)
    targets[0, 0], targets[0, 1], targets[0, 2] = 1.0, np.cos(2 * phi), np.sin(2 * phi)
    for _ in range(8):
        _, t = augment(torch.zeros(1, 1, 8, 8), targets, rng)
        c, s = float(t[0, 1, 0, 0]), float(t[0, 2, 0, 0])
        # Any flip or quarter turn maps phi to +-phi or +-phi + pi/2: 2phi' is one of four values.
        options = [(np.cos(2 * a), np.sin(2 * a)) for a in (phi, -phi, phi + np.pi / 2, -phi + np.pi / 2)]
        assert any(np.allclose((c, s), o, atol=1e-6) for o in options)


def test_train_save_metrics_figure_and_plan(data, tmp_path):
    result = train_ggcnn(config(data, tmp_path / "run", 2))
    run = tmp_path / "run"
    assert {"model.safetensors", "config.json", "metrics.jsonl", "losses.png"} <= {p.name for p in run.iterdir()}
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1]
    assert {"train_quality", "train_angle", "val_quality", "val_angle"} <= set(rows[0])
    assert np.isfinite(result["train_quality"])
    env = GraspEnv("builtin", SMALL)
    try:
        depth, _ = env.reset(seed=0)
        planner = make_planner("ggcnn", PlannerContext(env.camera, SMALL.gripper, run))
        plan = planner.plan(depth, np.random.default_rng(0))
        assert plan.position_probability.sum() == pytest.approx(1.0, abs=1e-4)
        assert plan.position_probability.reshape(-1).argmax() == plan.grasp.index(48)
    finally:
        env.close()


@pytest.mark.slow
def test_resume_gives_the_weights_of_an_uninterrupted_run(data, tmp_path):
    """More epochs continue the run; another setting is refused by name."""
    train_ggcnn(config(data, tmp_path / "full", 3))
    train_ggcnn(config(data, tmp_path / "part", 1))
    with pytest.raises(UserError, match="--lr"):  # another learning rate would splice two runs
        train_ggcnn(TrainGGCNNConfig(**{**config(data, tmp_path / "part", 3).__dict__, "resume": True, "lr": 0.5}))
    train_ggcnn(TrainGGCNNConfig(**{**config(data, tmp_path / "part", 3).__dict__, "resume": True}))
    a = load_file(str(tmp_path / "full" / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert len((tmp_path / "part" / "metrics.jsonl").read_text().splitlines()) == 3


@pytest.mark.slow
def test_the_thread_count_is_recorded_and_a_resume_with_another_warns(data, tmp_path, capsys):
    """Weights depend on how many threads summed them: each checkpoint says how many; a resume on another
    count goes on, saying it will not be the uninterrupted run bit for bit."""
    before = torch.get_num_threads()
    try:
        train_ggcnn(replace(config(data, tmp_path, 1), threads=1))
        assert json.loads((tmp_path / "config.json").read_text())["threads"] == 1
        assert json.loads((tmp_path / "state.json").read_text())["threads"] == 1
        capsys.readouterr()
        train_ggcnn(replace(config(data, tmp_path, 2), threads=2, resume=True))
        assert "with 2 training threads where it ran with 1" in capsys.readouterr().err
        assert json.loads((tmp_path / "config.json").read_text())["threads"] == 2
    finally:
        torch.set_num_threads(before)


def test_bad_checkpoints_are_one_line_errors(data, tmp_path):
    env_camera = GraspEnv("builtin", SMALL)
    ctx = lambda run: PlannerContext(env_camera.camera, SMALL.gripper, run)  # noqa: E731
    try:
        with pytest.raises(UserError, match="needs a checkpoint"):
            make_planner("ggcnn", ctx(None))
        with pytest.raises(UserError, match="not a run directory"):
            make_planner("ggcnn", ctx(tmp_path / "nothing"))
        train_ggcnn(config(data, tmp_path / "run", 1))
        (tmp_path / "run" / "model.safetensors").rename(tmp_path / "run" / "moved.safetensors")
        with pytest.raises(UserError, match="no weights"):
            make_planner("ggcnn", ctx(tmp_path / "run"))
        save_file({"other.weight": torch.zeros(3)}, str(tmp_path / "run" / "model.safetensors"))
        with pytest.raises(UserError, match="another architecture"):
            make_planner("ggcnn", ctx(tmp_path / "run"))
    finally:
        env_camera.close()


def test_sparse_targets_give_back_the_dense_maps_exactly():
    rng = np.random.default_rng(0)
    dense = np.zeros((5, 4, 6, 7), np.float32)
    for i in (0, 1, 3, 4):  # row 2 has no footprint at all
        v, u = rng.integers(0, 5), rng.integers(0, 6)
        dense[i, :, v:v + 2, u:u + 2] = rng.normal(size=(4, 2, 2))
    dense[4, 1, 5, 6] = -3.0  # a pixel where one map only is non-zero
    whole = SparseTargets.from_dense(dense)
    assert len(whole) == 5 and len(whole.pixels) == np.count_nonzero((dense != 0).any(axis=1))
    np.testing.assert_array_equal(whole[np.arange(5)], dense)
    np.testing.assert_array_equal(whole[np.array([4, 2, 0, 4])], dense[[4, 2, 0, 4]])
    np.testing.assert_array_equal(whole[np.array([], int)], dense[:0])
    joined = SparseTargets.concatenate([SparseTargets.from_dense(dense[:2]), SparseTargets.from_dense(dense[2:])])
    np.testing.assert_array_equal(joined[np.arange(5)], dense)


def test_a_dataset_loads_sparse_and_matches_its_parquet(data):
    import pyarrow.parquet as pq

    depth, targets = read_ggcnn_split(data, "train")
    files = sorted(data.glob("train-*.parquet"))
    table = pq.read_table(files[0])
    h, w = table.column("image_height")[0].as_py(), table.column("image_width")[0].as_py()
    dense = np.stack([table.column(k).combine_chunks().flatten().to_numpy().reshape(-1, h, w) for k in MAPS], 1)
    n = len(dense)
    np.testing.assert_array_equal(targets[np.arange(n)], dense)
    assert len(depth) == len(targets) and targets.values.nbytes + targets.pixels.nbytes < dense.nbytes / 20


@pytest.mark.slow
def test_a_checkpoint_records_its_library_releases_and_a_resume_on_others_warns(data, tmp_path, capsys):
    """Weights depend on the releases that computed them too: a resume on another says so, and goes on."""
    train_ggcnn(config(data, tmp_path, 1))
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["libraries"]["torch"] == torch.__version__ and state["libraries"]["numpy"] == np.__version__
    capsys.readouterr()
    train_ggcnn(replace(config(data, tmp_path, 2), resume=True))
    assert "other library releases" not in capsys.readouterr().err  # the same releases: nothing to say
    state = json.loads((tmp_path / "state.json").read_text())
    state["libraries"]["numpy"] = "1.0.0"
    (tmp_path / "state.json").write_text(json.dumps(state))
    train_ggcnn(replace(config(data, tmp_path, 3), resume=True))
    assert f"(numpy 1.0.0 -> {np.__version__})" in capsys.readouterr().err
    assert json.loads((tmp_path / "state.json").read_text())["libraries"]["numpy"] == np.__version__
