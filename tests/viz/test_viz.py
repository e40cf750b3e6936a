"""Rerun replay read back with Rerun's own reader, the PNG equivalent, and bad input."""

import numpy as np
import pytest

pytest.importorskip("rerun")

from rerun.chunk import RrdReader  # noqa: E402

from hybridgrasp.cli import main  # noqa: E402
from hybridgrasp.collect.stage import CollectConfig, collect  # noqa: E402
from hybridgrasp.errors import UserError  # noqa: E402
from hybridgrasp.sim import SceneConfig, SimConfig  # noqa: E402
from hybridgrasp.viz.figures import parse_selection  # noqa: E402
from hybridgrasp.viz.replay import CompareConfig, VizConfig, run, run_compare  # noqa: E402

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz")
    for policy in ("heuristic", "oracle", "random"):
        collect(CollectConfig(out=root / f"{policy}.mcap", policy=policy, episodes=3, seed=4, progress=False,
                              sim=SMALL))
    return root


def rows_per_entity(rrd) -> dict[str, int]:
    """Rows with data per entity and component, as Rerun's reader sees the file."""
    counts: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name and not name.startswith(("rerun.", "log_")) and "Indicator" not in name:
                key = f"{chunk.entity_path}|{name}"
                counts[key] = counts.get(key, 0) + sum(v is not None for v in batch.column(name).to_pylist())
    return counts


def test_saved_recording_has_every_entity_once_per_step(logs, tmp_path):
    rrd = tmp_path / "h.rrd"
    result, _ = run(VizConfig(logs=(logs / "heuristic.mcap",), save=rrd))
    assert result["steps"] == 3
    counts = rows_per_entity(rrd)
    for entity, component in [("/heuristic/camera/depth", "DepthImage:buffer"),
                              ("/heuristic/camera/grasp", "LineStrips2D:strips"),
                              ("/heuristic/policy/position_probability", "Image:buffer"),
                              ("/heuristic/policy/angle", "Image:buffer"),
                              ("/metrics/heuristic/success", "Scalars:scalars"),
                              ("/metrics/heuristic/reward", "Scalars:scalars")]:
        assert counts.get(f"{entity}|{component}") == 3, (entity, sorted(counts))


def test_log_without_maps_still_replays(logs, tmp_path):
    # The oracle logs a one-hot position map; strip maps by replaying a random log with --episodes.
    rrd = tmp_path / "r.rrd"
    run(VizConfig(logs=(logs / "random.mcap",), save=rrd, episodes="1-2"))
    counts = rows_per_entity(rrd)
    assert counts["/random/camera/depth|DepthImage:buffer"] == 2


@pytest.mark.slow
def test_png_equivalent_and_compare(logs, tmp_path):
    result, _ = run_compare(CompareConfig(a=logs / "heuristic.mcap", b=logs / "oracle.mcap", png=tmp_path / "png",
                                          save=tmp_path / "c.rrd"))
    assert result["episodes"] == 3 and len(result["png"]) == 3
    assert (tmp_path / "png" / "figure5.png").stat().st_size > 10_000
    counts = rows_per_entity(tmp_path / "c.rrd")
    assert counts["/heuristic/camera/depth|DepthImage:buffer"] == 3
    assert counts["/oracle/camera/depth|DepthImage:buffer"] == 3


def test_selection_parsing():
    assert parse_selection("0-2,5", list(range(10))) == [0, 1, 2, 5]
    assert parse_selection(None, [3, 4]) == [3, 4]
    with pytest.raises(ValueError, match="selection"):
        parse_selection("a-b", [1])


def test_bad_input_is_one_line(logs, tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_text("not mcap")
    assert main(["viz", str(bad), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    with pytest.raises(UserError, match="no episodes"):
        run(VizConfig(logs=(logs / "random.mcap",), save=tmp_path / "y.rrd", episodes="50-60"))


@pytest.mark.slow
def test_training_streams_curves_and_sample_maps_to_rerun(tmp_path):
    from hybridgrasp.train.hpg import train_pg
    from hybridgrasp.train.recipes import TrainHPGConfig

    tiny = SimConfig(scene=SceneConfig(image_size=32))
    cfg = TrainHPGConfig(out=tmp_path / "run", iterations=3, batch=2, eval_every=1, eval_episodes=1,
                        checkpoint_every=3, rerun=True, progress=False, sim=tiny)
    train_pg(cfg, "hpg")
    counts = rows_per_entity(tmp_path / "run" / "training.rrd")
    assert counts["/train/loss|Scalars:scalars"] == 3
    assert counts["/train/eval_success|Scalars:scalars"] == 3
    assert counts["/sample/position_probability|Image:buffer"] == 3
    assert counts["/sample/depth|DepthImage:buffer"] == 3


def test_the_depth_colour_range_runs_from_the_tallest_object_to_the_floor():
    """A 5 cm box on the floor 0.625 m below the camera: the colours span 0.575-0.625 m, not the image's
    whole range; an empty bin still gets a centimetre; a wall-top nearer than the box outside the grasp area
    does not stretch it."""
    from hybridgrasp.config import to_jsonable
    from hybridgrasp.viz.figures import depth_range

    env = to_jsonable(SimConfig(scene=SceneConfig(image_size=64)))
    depth = np.full((64, 64), 0.625, np.float32)
    depth[30:34, 28:36] = 0.575
    depth[:, :2] = 0.52  # a bin wall's top at the image edge, outside the grasp area
    assert depth_range(depth, env) == pytest.approx((0.575, 0.625))
    assert depth_range(np.full((64, 64), 0.625, np.float32), env) == pytest.approx((0.615, 0.625))
    assert depth_range(depth) == pytest.approx((0.575, 0.625))  # without the config: the median floor


@pytest.mark.slow
def test_a_clutter_round_replays_attempt_by_attempt_and_draws_as_a_strip(tmp_path):
    """Rerun: each attempt on the step timeline (and its place in the round on ``attempt``), the grasp labelled
    with the object it took, the objects left as a curve; --png: one strip per round."""
    sim = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=3))
    collect(CollectConfig(out=tmp_path / "pile.mcap", policy="heuristic", episodes=2, seed=4, progress=False, sim=sim))
    from hybridgrasp.logs import read_episodes

    rounds = list(read_episodes(tmp_path / "pile.mcap"))
    attempts = sum(len(e.steps) for e in rounds)
    result, _ = run(VizConfig(logs=(str(tmp_path / "pile.mcap"),), save=tmp_path / "p.rrd", png=tmp_path / "png"))
    assert result["steps"] == attempts
    assert [p.rsplit("/", 1)[1] for p in result["png"]] == ["round-00000.png", "round-00001.png"]
    counts = rows_per_entity(tmp_path / "p.rrd")
    assert counts["/heuristic/camera/grasp|LineStrips2D:labels"] == attempts
    assert counts["/metrics/heuristic/objects_left|Scalars:scalars"] == attempts
    labels = []
    for chunk in RrdReader(tmp_path / "p.rrd").stream():
        if chunk.entity_path == "/heuristic/camera/grasp" and not chunk.is_static:
            batch = chunk.to_record_batch()
            labels += [v[2] for v in batch.column("LineStrips2D:labels").to_pylist() if v is not None]
    assert labels == [s.object_name or "nothing" for e in rounds for s in e.steps]


@pytest.mark.slow
def test_a_search_round_logs_its_tries_and_draws_them(tmp_path):
    """The grasps ``search`` probed come back from the log as they were planned, and Rerun shows them."""
    sim = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=3))
    collect(CollectConfig(out=tmp_path / "s.mcap", policy="search", episodes=2, seed=4, progress=False, sim=sim))
    from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
    from hybridgrasp.logs import read_episodes

    logged = list(read_episodes(tmp_path / "s.mcap"))
    fresh = list(run_episodes(RolloutSpec("search", "builtin", sim, seed=4), [0, 1]))
    assert [s.tried for e in logged for s in e.steps] == [s.tried for e in fresh for s in e.steps]
    assert all(s.tried and s.tried[-1].grasp == s.grasp for e in logged for s in e.steps if s.success)
    attempts = sum(len(e.steps) for e in logged)
    result, _ = run(VizConfig(logs=(str(tmp_path / "s.mcap"),), save=tmp_path / "s.rrd", png=tmp_path / "png"))
    assert result["steps"] == attempts and len(result["png"]) == 2
    assert rows_per_entity(tmp_path / "s.rrd")["/search/camera/tried|Points2D:positions"] == attempts



def test_a_grasp_panel_marks_failed_probes_and_a_teacher_label_elsewhere():
    """A dagger step: the learner's failed grasp at (10, 12), the teacher's probes a miss at (30, 5) and a lift at
    (20, 40). The panel draws the miss as a cross and the lift as a ring; a probe at the grasp itself is not a
    label, so a search step (its lifting probe is its grasp) has no ring."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hybridgrasp.logs import Episode, Step
    from hybridgrasp.sim import Grasp
    from hybridgrasp.sim.grasp import Tried
    from hybridgrasp.viz.png import draw_grasp

    def marks(grasp, tried, success):
        step = Step(step=0, grasp=grasp, source="policy", reward=float(success), success=success,
                    failure=None if success else "missed", object_name=None, objects=("cube",),
                    world=(0.0, 0.0, 0.1, 0.0), sim_time=1.0, depth=np.full((48, 48), 0.7, np.float32), tried=tried)
        episode = Episode(0, 1, ("cube",), (step,), planner="dagger", object_set="builtin",
                          env={"scene": {"layout": "pile", "image_size": 48}})
        fig, ax = plt.subplots()
        draw_grasp(ax, episode, step)
        out = {(line.get_marker(), line.get_markerfacecolor() == "none"): list(zip(line.get_xdata(), line.get_ydata(),
                                                                              strict=True))
               for line in ax.lines if line.get_marker() in ("x", "o") and line.get_markersize() > 3}
        plt.close(fig)
        return out

    learner, miss, lift = Grasp(10, 12, 0.0), Grasp(30, 5, 0.3), Grasp(20, 40, 1.0)
    assert marks(learner, (Tried(miss, False), Tried(lift, True)), False) == {("x", False): [(30, 5)],
                                                                              ("o", True): [(20, 40)]}
    assert marks(lift, (Tried(miss, False), Tried(lift, True)), True) == {("x", False): [(30, 5)]}
