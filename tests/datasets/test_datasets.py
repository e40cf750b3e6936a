"""GGCNN sets and H-PG batches from logs: targets, split, readers we did not write, errors."""

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.datasets.ggcnn import GGCNNDatasetConfig, build_ggcnn_dataset, footprint_maps, in_validation, run
from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset
from hybridgrasp.errors import UserError
from hybridgrasp.logs import Episode, LogWriter, Step, reward_to_go
from hybridgrasp.sim import Grasp, SceneConfig, SimConfig
from hybridgrasp.sim.jaws import Footprint
from hybridgrasp.train.objective import centred

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    collect(CollectConfig(out=root / "h.mcap", policy="oracle", episodes=12, seed=1, progress=False, sim=SMALL))
    collect(CollectConfig(out=root / "r.mcap", policy="random", episodes=3, seed=1, progress=False, sim=SMALL))
    return root


def test_footprint_is_an_oriented_rectangle_with_the_angle_encoded():
    maps = footprint_maps((64, 64), 30, 20, math.pi / 2, Footprint(length=11, width=3))
    vs, us = np.nonzero(maps["quality"])
    assert (vs.max() - vs.min() + 1, us.max() - us.min() + 1) in {(11, 3), (12, 3), (11, 4), (12, 4)}
    assert np.allclose(maps["cos2"][maps["quality"] > 0], -1.0) and np.allclose(maps["sin2"], 0.0, atol=1e-6)
    assert maps["quality"][20, 30] == 1.0 and maps["quality"][0, 0] == 0.0


def test_footprint_masks_are_those_measured_with_opencv4():
    """200 jaw footprints at random pixels and angles to the bit, as OpenCV 4.14.0's fillPoly drew them (the
    GGCNN targets' and H-PG's angle footprint): a release that draws them otherwise fails here, not in a number."""
    import hashlib

    rng, footprint, digest = np.random.default_rng(11), Footprint(9.5, 7.2), hashlib.sha256()
    for _ in range(200):
        u, v, angle = int(rng.integers(0, 128)), int(rng.integers(0, 128)), float(rng.uniform(-math.pi, math.pi))
        mask = footprint.mask((128, 128), u, v, angle)
        assert mask[v, u] == 1 and 40 <= mask.sum() <= 110
        digest.update(mask.tobytes())
    assert digest.hexdigest() == "5fcad7e59917524e08defc714d6c338121d195cfaa6762d04f6a6cbda8d1cc23"


def test_split_is_fixed_and_near_the_fraction():
    picks = [in_validation(seed, 0.2) for seed in range(2000)]
    assert picks == [in_validation(seed, 0.2) for seed in range(2000)]
    assert 0.17 < np.mean(picks) < 0.23


@pytest.mark.slow
def test_ggcnn_dataset_from_logs(logs, tmp_path):
    card = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap", logs / "r.mcap"), out=tmp_path / "d",
                                                  rows_per_file=4))
    assert card["successes"] == card["split"]["train"] + card["split"]["val"] > 0
    files = sorted((tmp_path / "d").glob("*.parquet"))
    assert len(files) == card["files"]["train"] + card["files"]["val"] and len(files) >= 2
    table = pq.read_table(files[0]).to_pandas()  # pandas reads the files as they are
    row = table.iloc[0]
    assert len(row["depth"]) == 48 * 48 and len(row["quality"]) == 48 * 48
    q = np.asarray(row["quality"]).reshape(48, 48)
    assert q[row["v"], row["u"]] == 1.0
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["sources"][0]["sha256"]
    import duckdb
    import polars as pl

    assert pl.read_parquet(files[0]).height == len(table)
    count = duckdb.sql(f"select count(*) from read_parquet('{tmp_path / 'd'}/*.parquet')").fetchall()[0][0]
    assert count == card["successes"]
    again = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap", logs / "r.mcap"), out=tmp_path / "e",
                                                   rows_per_file=4))
    assert again["split"] == card["split"]


def test_footprint_fraction_sets_the_quality_footprint_length(logs, tmp_path):
    """The centre third of the jaw span (Morrison et al.) by default; a larger fraction draws a longer one."""
    areas = {}
    for fraction in (1 / 3, 2 / 3):
        out = tmp_path / f"d{fraction:.2f}"
        build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap",), out=out, footprint_fraction=fraction))
        table = pq.read_table(sorted(out.glob("*.parquet"))).to_pandas()
        areas[fraction] = np.mean([np.count_nonzero(q) for q in table["quality"]])
    assert 1.6 < areas[2 / 3] / areas[1 / 3] < 2.4
    with pytest.raises(ValueError, match="footprint_fraction"):
        GGCNNDatasetConfig(logs=(logs / "h.mcap",), footprint_fraction=0.0)


def test_max_successes_takes_the_first_ones_and_stops_reading(logs, tmp_path):
    full = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap",), out=tmp_path / "all"))
    assert full["successes"] >= 3
    card = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap",), out=tmp_path / "two", max_successes=2))
    assert card["successes"] == 2 and card["episodes_read"] < full["episodes_read"]
    assert card["stopped_at_max_successes"] and not full["stopped_at_max_successes"]
    _, text = run(GGCNNDatasetConfig(logs=(logs / "h.mcap",), out=tmp_path / "two-again", max_successes=2))
    assert "stopped at --max-successes 2" in text
    first = pq.read_table(sorted((tmp_path / "all").glob("*.parquet"))).to_pandas()
    taken = pq.read_table(sorted((tmp_path / "two").glob("*.parquet"))).to_pandas()
    key = ["episode", "step"]
    expected = first.sort_values(key)[key].head(2).to_numpy().tolist()
    assert taken.sort_values(key)[key].to_numpy().tolist() == expected


def test_logs_without_successes_are_an_error(logs, tmp_path):
    with pytest.raises(UserError, match="no successful grasps"):
        build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "r.mcap",), out=tmp_path / "d"))


def test_mismatched_image_sizes_are_an_error(logs, tmp_path):
    other = tmp_path / "o.mcap"
    collect(CollectConfig(out=other, policy="oracle", episodes=2, seed=1, progress=False,
                          sim=SimConfig(scene=SceneConfig(image_size=32))))
    with pytest.raises(UserError, match="depth image is"):
        build_ggcnn_dataset(GGCNNDatasetConfig(logs=(logs / "h.mcap", other), out=tmp_path / "d"))


def test_pg_batches_carry_reward_to_go(logs, tmp_path):
    card = build_pg_dataset(PGDatasetConfig(logs=(logs / "h.mcap",), out=tmp_path / "pg"))
    table = pq.read_table(sorted((tmp_path / "pg").glob("batch-*.parquet"))[0]).to_pandas()
    assert card["rows"] == 12 and list(table["reward_to_go"]) == list(table["reward"])  # one step an episode
    assert set(table.columns) >= {"depth", "pixel", "angle", "reward", "reward_to_go", "exploration", "iteration"}


def test_reward_to_go_and_centred_advantage_by_hand():
    assert reward_to_go([1, 0, 1, 1]).tolist() == [3, 2, 2, 1]
    assert reward_to_go([0, 0]).tolist() == [0, 0]
    assert centred([1, 0, 0, 1, 1]).tolist() == pytest.approx([0.4, -0.6, -0.6, 0.4, 0.4])


def test_pg_batches_carry_the_reward_to_go_of_multi_step_episodes(tmp_path):
    """A 4-step episode with rewards 1, 0, 1, 1 and a 2-step one with 0, 1, written as a log: `dataset pg`
    gives each step its return over the rest of its episode, 3, 2, 2, 1 and 1, 1 (Eq. 6)."""
    depth = np.full((48, 48), 0.7, np.float32)

    def episode(index: int, rewards: list[float]) -> Episode:
        steps = tuple(Step(step=t, grasp=Grasp(10 + t, 20, 0.1 * t), source="policy", reward=r, success=r > 0,
                           failure=None if r > 0 else "missed", object_name="cube", objects=("cube", "duck"),
                           world=(0.0, 0.0, 0.1, 0.0), sim_time=1.0 + t, depth=depth)
                      for t, r in enumerate(rewards))
        return Episode(index, 100 + index, ("cube", "duck"), steps, planner="heuristic", object_set="builtin")

    with LogWriter(tmp_path / "m.mcap", SMALL, {}) as writer:
        writer.write(episode(0, [1.0, 0.0, 1.0, 1.0]))
        writer.write(episode(1, [0.0, 1.0]))
    build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "m.mcap",), out=tmp_path / "pg", progress=False))
    table = pq.read_table(sorted((tmp_path / "pg").glob("batch-*.parquet"))).to_pandas()
    assert table["episode"].tolist() == [0, 0, 0, 0, 1, 1] and table["step"].tolist() == [0, 1, 2, 3, 0, 1]
    assert table["reward_to_go"].tolist() == [3.0, 2.0, 2.0, 1.0, 1.0, 1.0]
    assert table["pixel"].tolist()[:2] == [20 * 48 + 10, 20 * 48 + 11]


def test_a_ggcnn_set_from_clutter_rounds_takes_every_success_with_the_image_it_was_planned_on(tmp_path):
    """A pile round of 4 attempts (success, failure, success, success), each planned on its own image: the set
    holds the three successes, each row the depth its grasp was planned on; the card names the objects seen."""
    def image(t: int) -> np.ndarray:
        return np.full((48, 48), 0.6 + 0.01 * t, np.float32)

    steps = tuple(Step(step=t, grasp=Grasp(10 + t, 20, 0.1 * t), source="policy", reward=float(ok), success=ok,
                       failure=None if ok else "slipped", object_name=name, objects=("cube", "duck", "mug")[t // 2:],
                       world=(0.0, 0.0, 0.1, 0.0), sim_time=1.0 + t, depth=image(t))
                  for t, (ok, name) in enumerate([(True, "cube"), (False, "duck"), (True, "duck"), (True, "mug")]))
    pile = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=3))
    record = Episode(0, 7, ("cube", "duck", "mug"), steps, planner="heuristic", object_set="builtin",
                     env={"scene": {"layout": "pile", "image_size": 48}}, cleared=("cube", "duck", "mug"))
    with LogWriter(tmp_path / "pile.mcap", pile, {}) as writer:
        writer.write(record)
    card = build_ggcnn_dataset(GGCNNDatasetConfig(logs=(tmp_path / "pile.mcap",), out=tmp_path / "g", val_fraction=0.0,
                                                  progress=False))
    assert card["successes"] == 3 and card["object_sets"] == {"builtin": ["cube", "duck", "mug"]}
    table = pq.read_table(sorted((tmp_path / "g").glob("train-*.parquet"))).to_pandas()
    assert table["step"].tolist() == [0, 2, 3] and table["object"].tolist() == ["cube", "duck", "mug"]
    for step, depth in zip(table["step"], table["depth"], strict=True):
        assert np.array_equal(np.asarray(depth, np.float32).reshape(48, 48), image(step))


def test_probe_labels_relabel_failed_grasps_with_the_first_other_probe_that_lifted(tmp_path):
    """A dagger round of 4 attempts, the learner's outcomes success, failure, failure, failure: step 1's probes
    (a miss, then a lift at (30, 31)) relabel it; step 2's only lifting probe is its own failed grasp (a probe
    and its execution disagreed), step 3's probes all missed, so both are kept. With --probe-labels the rewards
    are 1, 1, 0, 0 and the returns 2, 1, 0, 0; without it 1, 0, 0, 0 and 1, 0, 0, 0."""
    from hybridgrasp.sim.grasp import Tried

    depth = np.full((48, 48), 0.7, np.float32)
    lift = Grasp(30, 31, 0.5)
    probes = [(Tried(lift, True),), (Tried(Grasp(5, 5, 0.0), False), Tried(lift, True)),
              (Tried(Grasp(12, 20, 0.2), True),), (Tried(Grasp(5, 5, 0.0), False),)]
    steps = tuple(Step(step=t, grasp=Grasp(10 + t, 20, 0.1 * t), source="policy", reward=float(t == 0), success=t == 0,
                       failure=None if t == 0 else "missed", object_name="cube", objects=("cube", "duck"),
                       world=(0.0, 0.0, 0.1, 0.0), sim_time=1.0 + t, depth=depth, tried=probes[t])
                  for t in range(4))
    pile = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=2))
    record = Episode(0, 7, ("cube", "duck"), steps, planner="dagger", object_set="builtin",
                     env={"scene": {"layout": "pile", "image_size": 48}}, cleared=("cube",))
    with LogWriter(tmp_path / "d.mcap", pile, {}) as writer:
        writer.write(record)
    rows = {}
    for labels in (False, True):
        out = tmp_path / f"pg-{labels}"
        card = build_pg_dataset(PGDatasetConfig(logs=(tmp_path / "d.mcap",), out=out, probe_labels=labels,
                                                progress=False))
        assert card["probe_labelled"] == (1 if labels else None)
        rows[labels] = pq.read_table(sorted(out.glob("batch-*.parquet"))).to_pandas()
    assert rows[False]["reward"].tolist() == [1, 0, 0, 0] and rows[False]["reward_to_go"].tolist() == [1, 0, 0, 0]
    assert rows[True]["reward"].tolist() == [1, 1, 0, 0] and rows[True]["reward_to_go"].tolist() == [2, 1, 0, 0]
    assert rows[True]["pixel"].tolist() == [20 * 48 + 10, 31 * 48 + 30, 20 * 48 + 12, 20 * 48 + 13]
    assert rows[True]["angle"].tolist()[1] == pytest.approx(0.5)
    card, text = run(GGCNNDatasetConfig(logs=(tmp_path / "d.mcap",), out=tmp_path / "g", val_fraction=0.0,
                                        probe_labels=True, progress=False))
    assert card["successes"] == 2 and card["probe_labelled"] == 1 and "1 failed grasps relabelled" in text
    table = pq.read_table(sorted((tmp_path / "g").glob("train-*.parquet"))).to_pandas()
    assert table["step"].tolist() == [0, 1] and (table["u"].tolist(), table["v"].tolist()) == ([10, 30], [20, 31])


def test_probe_labels_on_logs_without_probes_say_they_changed_nothing(logs, tmp_path):
    card, text = run(GGCNNDatasetConfig(logs=(logs / "h.mcap",), out=tmp_path / "g", probe_labels=True,
                                        progress=False))
    assert card["probe_labelled"] == 0 and "relabelled nothing" in text


@pytest.mark.slow
def test_a_sensors_holes_are_filled_in_both_datasets(tmp_path):
    """Logs collected under the sensor model hold NaN holes; the datasets hold them filled, as planners see them."""
    import pyarrow.parquet as pq

    from hybridgrasp.cli import main
    from hybridgrasp.logs.reader import read_episodes

    log = tmp_path / "k.mcap"
    assert main(["collect", "--policy", "heuristic", "--episodes", "4", "--sim.scene.layout", "pile",
                 "--sim.scene.depth-noise.sensor", "kinect", "--out", str(log), "--no-progress"]) == 0
    assert any(np.isnan(s.depth).any() for e in read_episodes(log) for s in e.steps)  # the log keeps what was seen
    for kind in ("ggcnn", "pg"):
        assert main(["dataset", kind, str(log), "--out", str(tmp_path / kind), "--no-progress"]) == 0
        for part in sorted((tmp_path / kind).glob("*.parquet")):
            depth = pq.read_table(part, columns=["depth"]).column("depth").to_pylist()
            assert depth and all(np.isfinite(np.asarray(d, dtype=np.float32)).all() for d in depth), part
