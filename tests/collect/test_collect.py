"""The collect stage end to end through function calls: log contents, determinism, resume, errors."""

import json

import pytest

from hybridgrasp.cli import main
from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.errors import UserError
from hybridgrasp.logs import format as lf
from hybridgrasp.logs.reader import LogScan, read_episodes, scan_log
from hybridgrasp.sim import SceneConfig, SimConfig

SMALL = SimConfig(scene=SceneConfig(image_size=48))


def run_collect(out, episodes=4, workers=1, seed=0, policy="heuristic", sim=SMALL, **kw):
    return collect(CollectConfig(out=out, policy=policy, episodes=episodes, workers=workers, seed=seed,
                                 progress=False, sim=sim, **kw))


def payloads(path):
    raw = []
    list(scan_log(path, images=False, raw=raw))
    return raw


def test_collect_records_every_topic_and_summary(tmp_path):
    out = tmp_path / "h.mcap"
    result = run_collect(out, episodes=4)
    assert result["trials"] == 4
    resolved = json.loads((tmp_path / "h.config.json").read_text())
    assert resolved["policy"] == "heuristic" and resolved["sim"]["scene"]["image_size"] == 48
    topics = {t for t, _, _ in payloads(out)}
    assert topics == {lf.DEPTH, lf.CALIBRATION, lf.ANNOTATION, lf.POSITION_PROBABILITY, lf.ANGLE, lf.GRASP,
                      lf.EPISODE}
    episodes = list(read_episodes(out))
    assert [e.episode for e in episodes] == [0, 1, 2, 3]
    step = episodes[0].steps[0]
    assert step.depth.shape == (48, 48) and step.position_probability is not None and step.angle is not None
    assert episodes[0].planner == "heuristic" and episodes[0].env["scene"]["image_size"] == 48
    assert result["success_rate"] == sum(e.successes for e in episodes) / 4


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "policy"), [("single", "heuristic"), ("pile", "heuristic"), ("single", "hpg")])
def test_same_seed_gives_identical_payloads_whatever_the_worker_count(tmp_path, layout, policy, untrained_hpg):
    """Single grasps and clutter rounds (several attempts each, the scene carried between them) alike, and a
    learned planner's maps and samples: one worker in this process (torch's threads) and two (a thread each)."""
    sim = SimConfig(scene=SceneConfig(image_size=48, layout=layout, num_objects=None if layout == "single" else 3))
    kw = {"policy": policy, "sample": True, "checkpoint": untrained_hpg} if policy == "hpg" else {}
    run_collect(tmp_path / "a.mcap", episodes=4, workers=1, seed=5, sim=sim, **kw)
    run_collect(tmp_path / "b.mcap", episodes=4, workers=2, seed=5, sim=sim, **kw)
    run_collect(tmp_path / "c.mcap", episodes=4, workers=1, seed=6, sim=sim, **kw)
    a, b, c = (payloads(tmp_path / f"{n}.mcap") for n in "abc")
    assert a == b
    assert a != c
    if layout == "pile":
        assert any(len(e.steps) > 1 for e in read_episodes(tmp_path / "a.mcap"))


def test_existing_output_is_not_overwritten(tmp_path):
    out = tmp_path / "x.mcap"
    run_collect(out, episodes=1, policy="random")
    with pytest.raises(UserError, match="--resume"):
        run_collect(out, episodes=1, policy="random")


@pytest.mark.slow
def test_resume_after_a_kill_keeps_finished_episodes_and_matches_an_uninterrupted_run(tmp_path):
    full, cut = tmp_path / "full.mcap", tmp_path / "cut.mcap"
    run_collect(full, episodes=5, policy="random", seed=3)
    run_collect(cut, episodes=5, policy="random", seed=3, flush_seconds=0.0)  # a chunk per episode
    data = cut.read_bytes()
    cut.write_bytes(data[: len(data) // 3])  # as if killed: no footer, a partial chunk
    with pytest.warns(UserWarning, match="not finished cleanly"):
        kept = len(list(read_episodes(cut)))
    assert kept < 5
    result = run_collect(cut, episodes=5, policy="random", seed=3, resume=True)
    assert result["resumed_episodes"] == kept
    scan = LogScan(cut)
    assert len(list(scan_log(cut, scan=scan))) == 5 and scan.finished
    assert payloads(cut) == payloads(full)


def test_resume_refuses_a_log_of_another_run(tmp_path):
    out = tmp_path / "r.mcap"
    run_collect(out, episodes=1, policy="random", seed=1)
    with pytest.raises(UserError, match="seed"):
        run_collect(out, episodes=2, policy="random", seed=2, resume=True)


def test_cli_collect_json_and_bad_input(tmp_path, capsys):
    out = tmp_path / "cli.mcap"
    assert main(["collect", "--policy", "random", "--episodes", "2", "--out", str(out), "--no-progress",
                 "--sim.scene.image-size", "48", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["trials"] == 2 and result["bytes"] == out.stat().st_size
    assert main(["collect", "--objects", str(tmp_path / "none"), "--out", str(tmp_path / "y.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hybridgrasp: error:") and "\n" not in err
    assert main(["collect", "--policy", "nope", "--out", str(tmp_path / "z.mcap")]) == 2
    assert "unknown policy" in capsys.readouterr().err


@pytest.mark.slow
def test_corrupt_weights_with_workers_are_one_line_not_a_hang(tmp_path):
    """A planner that cannot load must fail in this process: inside a pool's initialiser multiprocessing
    would respawn the workers forever. Run as a subprocess with a timeout so a regression fails, not hangs."""
    import subprocess
    import sys

    from hybridgrasp.policies import ggcnn
    from hybridgrasp.policies.checkpoint import save_weights

    run = tmp_path / "ggcnn"
    save_weights(run, ggcnn.GGCNN(4).state_dict(), {"architecture": ggcnn.ARCHITECTURE, "channels": 4})
    (run / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    out = tmp_path / "x.mcap"
    code = ("import sys; from hybridgrasp.cli import main; sys.exit(main(sys.argv[1:]))")
    done = subprocess.run([sys.executable, "-c", code, "collect", "--policy", "ggcnn", "--checkpoint", str(run),
                           "--episodes", "2", "--workers", "2", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "safetensors" in done.stderr
    assert not out.exists()
