"""The console script: commands, --json output, and user errors as one line with exit status 2."""

import json
import subprocess
import sys

import pytest

from hybridgrasp.cli import COMMANDS, main


@pytest.mark.slow
def test_bench_model_json_reports_each_variant(capsys):
    assert main(["bench", "model", "--image-size", "32", "--batch", "2", "--repeats", "1", "--threads", "1",
                 "--variants", "relu_first", "channels_last", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["variants"]) == {"relu_first", "channels_last"}
    for v in out["variants"].values():  # a rate is the batch over the median of its timed runs
        assert len(v["train_runs_s"]) == len(v["inference_runs_s"]) == 1
        assert v["train_images_per_second"] == pytest.approx(2 / v["train_runs_s"][0])
        assert v["inference_images_per_second"] == pytest.approx(2 / v["inference_runs_s"][0])


@pytest.mark.slow
def test_bench_model_times_ggcnn_in_both_layouts(capsys):
    assert main(["bench", "model", "--network", "ggcnn", "--image-size", "32", "--batch", "2", "--repeats", "1",
                 "--threads", "1", "--variants", "baseline", "channels_last", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["network"] == "ggcnn" and out["parameters"] < 100_000  # GGCNN's ~70 k, not the actor's millions
    # GGCNN's convolutions at 32 px by hand: 2 * cin * cout * k^2 * pixels each
    layers = [(1, 16, 11, 32), (16, 16, 5, 32), (16, 16, 5, 16), (16, 16, 5, 16), (16, 32, 5, 8), (32, 32, 5, 8),
              (32, 16, 3, 16), (16, 16, 3, 32), (16, 4, 1, 32)]
    by_hand = sum(2 * cin * cout * k * k * size * size for cin, cout, k, size in layers) / 1e9
    assert out["inference_gflop_per_image"] == pytest.approx(by_hand, rel=1e-6)
    assert 2 < out["train_gflop_per_image"] / out["inference_gflop_per_image"] < 3  # backward: about twice forward
    v = out["variants"]["channels_last"]
    assert v["train_gflops"] == pytest.approx(v["train_images_per_second"] * out["train_gflop_per_image"])
    assert main(["bench", "model", "--network", "ggcnn", "--variants", "relu_first"]) == 2


@pytest.mark.slow
def test_bench_sim_json_reports_rates_for_each_worker_count(capsys):
    assert main(["bench", "sim", "--policy", "random", "--episodes", "4", "--repeats", "1", "--workers", "1", "2",
                 "--sim.scene.image-size", "48", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["trials_per_second"]) == {"1", "2"}
    rates = result["trials_per_second"]
    assert result["speedup"] == {"1": 1.0, "2": pytest.approx(rates["2"] / rates["1"])}
    # the success rate is that of the same four seeded episodes run directly
    from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
    from hybridgrasp.sim import SceneConfig, SimConfig

    spec = RolloutSpec("random", "builtin", SimConfig(scene=SceneConfig(image_size=48)), seed=0, keep_images=False)
    assert result["success_rate"] == sum(e.successes for e in run_episodes(spec, [0, 1, 2, 3])) / 4


@pytest.mark.slow
def test_bench_sim_on_clutter_reports_rounds_and_the_cost_against_single_trials(capsys):
    assert main(["bench", "sim", "--policy", "heuristic", "--episodes", "2", "--repeats", "1", "--workers", "1",
                 "--sim.scene.image-size", "48", "--sim.scene.layout", "pile", "--sim.scene.num-objects", "3",
                 "--no-writer", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    attempts, rounds = result["trials_per_second"]["1"], result["rounds_per_second"]["1"]
    assert 0 < rounds < attempts  # a round is at least one attempt
    assert result["attempt_cost_over_single"] == pytest.approx(result["single_trials_per_second"] / attempts)


def test_bench_sim_with_a_placed_camera_times_its_reprojection(capsys):
    assert main(["bench", "sim", "--episodes", "1", "--repeats", "1", "--workers", "1", "--no-writer", "--json",
                 "--sim.scene.view.position", "0", "-0.4", "0.69", "--sim.scene.view.width", "160",
                 "--sim.scene.view.height", "120"]) == 0
    r = json.loads(capsys.readouterr().out)["reprojection_ms"]
    assert r["image"] == "160x120" and r["samples"] == 100 and 0 < r["median"] <= r["p90"]
    assert main(["bench", "sim", "--episodes", "1", "--repeats", "1", "--workers", "1", "--no-writer",
                 "--json"]) == 0
    assert "reprojection_ms" not in json.loads(capsys.readouterr().out)  # the top-down camera reprojects nothing


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bench", "sim", "--objects", "/no/such/dir", "--episodes", "1"], "/no/such/dir"),
        (["bench", "sim", "--episodes", "0"], "episodes"),
        (["bench", "sim", "--sim.gripper.grip-force", "-3"], "grip_force"),
        (["bench", "sim", "--policy", "psychic", "--episodes", "1"], "unknown policy"),
        (["logs", "info", "pyproject.toml"], "not an MCAP file"),
        (["logs", "info", "missing.mcap"], "does not exist"),
        (["frobnicate"], "unknown command"),
    ],
)
def test_user_errors_are_one_line_with_status_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "Traceback" not in err
    assert len(err.splitlines()) == 1 or argv == ["frobnicate"]


def test_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(" ".join(c.words) in out for c in COMMANDS)


@pytest.mark.parametrize("argv", [["dataset"], ["dataset", "--help"], ["train", "-h"]])
def test_a_group_with_or_without_help_lists_its_commands(argv, capsys):
    assert main(argv) == 0
    out = capsys.readouterr().out
    group = [" ".join(c.words) for c in COMMANDS if c.words[0] == argv[0]]
    assert all(name in out for name in group) and "collect" not in out


@pytest.mark.slow
def test_console_script_json_stdout_is_clean():
    proc = subprocess.run([sys.executable, "-m", "hybridgrasp.cli", "bench", "sim", "--episodes", "1", "--repeats",
                           "1", "--workers", "1", "--sim.scene.image-size", "32", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["benchmark"] == "sim"


def test_output_into_a_closed_pipe_ends_quietly():
    """`hybridgrasp … | head` where head has gone: status 0 and no traceback."""
    import os

    read, write = os.pipe()
    os.close(read)  # the reader has left before the first line
    try:
        proc = subprocess.run([sys.executable, "-m", "hybridgrasp.cli", "--help"], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_a_trainer_without_recipe_gets_its_default_recipes_settings():
    import dataclasses

    from hybridgrasp.cli import _config
    from hybridgrasp.train.equi import LEARNER, RECIPES, TrainEquiConfig

    command = next(c for c in COMMANDS if c.words == ("train", "equi"))
    cfg = _config(command, [])
    assert (cfg.recipe, cfg.average) == (LEARNER, dict(RECIPES[LEARNER].settings)["average"]) and cfg.average > 0
    assert _config(command, ["--recipe", "equi"]).average == 0.0  # the recipe that predates averaging
    plain = dataclasses.replace(cfg, recipe="equi", average=0.0)
    assert plain == _config(command, ["--recipe", "equi"])
    assert TrainEquiConfig().average == 0.0  # a run saved before the setting existed counts as without it
    hpg = next(c for c in COMMANDS if c.words == ("train", "hpg"))
    assert _config(hpg, []) == _config(hpg, ["--recipe", "paper"])
