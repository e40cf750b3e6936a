"""`--backend ray`: the same payloads as the pool, weights through the object store, a killed actor replaced
with nothing lost or doubled, and the bad inputs. One local Ray (127.0.0.1) for the whole module."""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from hybridgrasp.collect.backends import BackendOptions, make_runner  # noqa: E402
from hybridgrasp.collect.rollout import RolloutSpec, run_episodes  # noqa: E402
from hybridgrasp.collect.stage import CollectConfig, collect  # noqa: E402
from hybridgrasp.logs.digest import topic_digests  # noqa: E402
from hybridgrasp.sim import SceneConfig, SimConfig  # noqa: E402

pytestmark = pytest.mark.slow
SMALL = SimConfig(scene=SceneConfig(image_size=48))
RAY = BackendOptions("ray")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """A Ray of this module's own (never one already running here), whose actors make their temporary folders
    in a folder of its own, so that what the tests find there is theirs alone. Yields that folder."""
    actors_tmp = Path(tempfile.mkdtemp(prefix="hg-ray-actors-"))
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
             object_store_memory=200 * 1024 * 1024, _node_ip_address="127.0.0.1",
             runtime_env={"env_vars": {"TMPDIR": str(actors_tmp)}})
    yield actors_tmp
    ray.shutdown()
    shutil.rmtree(actors_tmp, ignore_errors=True)


@pytest.mark.parametrize("policy", ["heuristic", "hpg"])
def test_ray_logs_have_the_pools_payloads(tmp_path, untrained_hpg, objects, policy, local_ray):
    """The same seed through the pool (2 workers) and through 2 Ray actors: every topic's payload digest
    equal, for the heuristic and for a sampling learned planner, on each object set (YCB's files shipped
    through the object store); the actors' unpacked files are gone after it."""
    logs = {}
    for backend in ("local", "ray"):
        logs[backend] = tmp_path / f"{backend}.mcap"
        collect(CollectConfig(out=logs[backend], policy=policy, episodes=6, seed=4, workers=2, backend=backend,
                              objects=objects, progress=False, sim=SMALL, sample=policy == "hpg",
                              checkpoint=untrained_hpg if policy == "hpg" else None))
    assert topic_digests(logs["ray"]) == topic_digests(logs["local"])
    assert not list(local_ray.glob("hybridgrasp-actor-*"))


def test_training_on_ray_gives_the_weights_of_training_in_process(tmp_path):
    """H-PG's rollouts on Ray actors, the weights handed over through the object store each iteration:
    the run ends with the weights of the same run with one in-process worker."""
    from safetensors.torch import load_file

    from hybridgrasp.train.hpg import train_pg
    from hybridgrasp.train.recipes import TrainHPGConfig

    def run(out, **kw):
        cfg = TrainHPGConfig(out=out, iterations=3, batch=2, switch_fraction=0.34, explore_fraction=0.5,
                             eval_every=3, eval_episodes=2, checkpoint_every=1, progress=False,
                             sim=SimConfig(scene=SceneConfig(image_size=32)), **kw)
        train_pg(cfg, "hpg")
        return load_file(str(out / "model.safetensors"))

    here, there = run(tmp_path / "local"), run(tmp_path / "ray", backend="ray", workers=2)
    assert all(bool((here[k] == there[k]).all()) for k in here)
    a, b = (topic_digests(tmp_path / r / "rollouts-00001.mcap") for r in ("ray", "local"))
    assert a.pop("/episode") != b.pop("/episode")  # it names the run directory, which differs
    assert a == b


def test_a_killed_actor_is_replaced_and_nothing_is_lost_or_doubled(local_ray):
    """SIGKILL one actor's process after the first record: its episodes run again on a new actor, every
    index comes back once, in order, with the payload an uninterrupted run gives."""
    spec = RolloutSpec("heuristic", "builtin", SMALL, seed=11)
    expected = list(run_episodes(spec, list(range(10))))
    with make_runner(spec, 2, RAY) as runner:
        victim = runner.where()[1][0]
        assert len(list(local_ray.glob(f"hybridgrasp-actor-{victim}-*"))) == 1  # the actors' folders are there
        got = []
        for record in runner.run(list(range(10))):
            if not got:
                os.kill(victim, signal.SIGKILL)
            got.append(record)
        assert runner.replaced >= 1
        assert victim not in {pid for pid, _ in runner.where()}
    assert [r.episode for r in got] == list(range(10))
    assert not list(local_ray.glob(f"hybridgrasp-actor-{victim}-*"))  # its successor swept it
    for a, b in zip(got, expected, strict=True):
        assert a.seed == b.seed and [s.grasp for s in a.steps] == [s.grasp for s in b.steps]
        assert all((sa.depth == sb.depth).all() for sa, sb in zip(a.steps, b.steps, strict=True))


def _cli(*args, prelude: str = "") -> subprocess.CompletedProcess:
    code = f"{prelude}import sys; from hybridgrasp.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=180)


def test_ray_without_the_extra_and_a_bad_address_are_one_line_errors(tmp_path):
    args = ["collect", "--episodes", "1", "--backend", "ray", "--no-progress", "--out", str(tmp_path / "x.mcap")]
    missing = _cli(*args, prelude="import sys; sys.modules['ray'] = None; ")
    assert missing.returncode == 2 and "pip install -e '.[ray]'" in missing.stderr
    assert missing.stderr.count("\n") == 1
    bad = _cli(*args, "--ray-address", "127.0.0.1:1")
    assert bad.returncode == 2 and "cannot reach a Ray cluster at '127.0.0.1:1'" in bad.stderr, bad.stderr
    assert bad.stderr.count("\n") == 1
    assert not (tmp_path / "x.mcap").exists()
    wrong = _cli("collect", "--backend", "spark", "--out", str(tmp_path / "y.mcap"))
    assert wrong.returncode == 2 and "backend must be one of local, ray" in wrong.stderr


def test_a_new_actor_sweeps_the_folders_of_dead_actors_only(tmp_path):
    """Folders of actors whose process is gone are removed; a live process's, this process's and other names stay."""
    from hybridgrasp.collect.ray_backend import sweep_dead_actors

    dead = subprocess.Popen(["true"])  # a process that has exited and been reaped: its pid names a dead actor
    dead.wait()
    names = (f"hybridgrasp-actor-{dead.pid}-abc", f"hybridgrasp-actor-{os.getpid()}-x",
             f"hybridgrasp-actor-{os.getppid()}-y", "hybridgrasp-actor-old", "hybridgrasp-weights-1")
    folders = {name: tmp_path / name for name in names}
    for folder in folders.values():
        (folder / "objects").mkdir(parents=True)
    assert sweep_dead_actors(tmp_path) == [folders[f"hybridgrasp-actor-{dead.pid}-abc"]]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(set(folders) - {f"hybridgrasp-actor-{dead.pid}-abc"})
