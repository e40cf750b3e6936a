"""A two-node Ray cluster on this machine (`ray start --head` and a second `ray start --address`, one CPU
each, on 127.0.0.1): a collect joins it (by --ray-address or $RAY_ADDRESS), its actors live on both nodes, and its
log has the pool's payloads."""

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("ray")

from hybridgrasp.collect.stage import CollectConfig, collect  # noqa: E402
from hybridgrasp.logs.digest import topic_digests  # noqa: E402
from hybridgrasp.sim import SceneConfig, SimConfig  # noqa: E402

pytestmark = pytest.mark.slow
RAY = str(Path(sys.executable).parent / "ray")
SMALL = SimConfig(scene=SceneConfig(image_size=48))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_start(*args: str) -> int:
    """`ray start ARGS` in a session of its own: its nodes' processes stay in its process group, so the test
    stops them, and only them, with one signal (`ray stop` would stop every Ray on this machine)."""
    start = subprocess.Popen([RAY, "start", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    _, err = start.communicate(timeout=120)
    assert start.returncode == 0, err[-2000:]
    return start.pid  # the leader of the new session's process group


@pytest.fixture(scope="module")
def cluster():
    """The head and a worker node, each with one CPU and a small object store, in a temporary folder of their
    own (so a Ray started elsewhere on this machine never finds them); their process groups killed at the end."""
    if shutil.which(RAY) is None:
        pytest.skip("the ray command is not installed beside this Python")
    port = free_port()
    temp = tempfile.mkdtemp(prefix="hg-ray-")  # short: Ray's Unix sockets live under it
    common = ["--num-cpus", "1", "--object-store-memory", str(100 * 1024 * 1024), "--disable-usage-stats",
              "--node-ip-address", "127.0.0.1", "--temp-dir", temp]
    groups = []
    try:
        groups.append(_ray_start("--head", "--port", str(port), "--include-dashboard=false", *common))
        groups.append(_ray_start("--address", f"127.0.0.1:{port}", *common))
        yield f"127.0.0.1:{port}"
    finally:
        for group in groups:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(group, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.parametrize("joined_by", ["--ray-address", "RAY_ADDRESS"])
def test_a_collect_spreads_its_actors_over_both_nodes(cluster, tmp_path, joined_by):
    """Two workers on a cluster of two one-CPU nodes: one actor on each; the log equals the pool's. The
    collect runs in its own process, a driver joining the cluster by address (the option, or Ray's
    environment variable with no option), as a user's would."""
    address = f"'{cluster}'" if joined_by == "--ray-address" else "None"
    code = ("import json, sys; from pathlib import Path; from hybridgrasp.collect.stage import CollectConfig, collect; "
            "from hybridgrasp.sim import SceneConfig, SimConfig; "
            f"r = collect(CollectConfig(out=Path(sys.argv[1]), policy='heuristic', episodes=6, seed=4, workers=2, "
            f"backend='ray', ray_address={address}, progress=False, "
            "sim=SimConfig(scene=SceneConfig(image_size=48)))); "
            "print(json.dumps({'nodes': r['ray_nodes']}))")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    if joined_by == "RAY_ADDRESS":
        env["RAY_ADDRESS"] = cluster
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ray.mcap")], capture_output=True, text=True,
                         timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert '"nodes": 2' in out.stdout
    collect(CollectConfig(out=tmp_path / "pool.mcap", policy="heuristic", episodes=6, seed=4, workers=2,
                          progress=False, sim=SMALL))
    assert topic_digests(tmp_path / "ray.mcap") == topic_digests(tmp_path / "pool.mcap")
