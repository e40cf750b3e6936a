"""What the Ray the project starts lets in: a client without its token is refused; something at a cluster address
that is not Ray is refused within seconds, not retried for minutes."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("ray")
pytestmark = pytest.mark.slow

DRIVER = """
import sys, time
import ray
from hybridgrasp.collect.ray_backend import connect
connect(None)
print(ray.get_runtime_context().gcs_address, flush=True)
time.sleep(120)
"""
CLIENT = """
import sys
import ray
try:
    ray.init(address=sys.argv[1], log_to_driver=False, configure_logging=False)
    print("joined", ray.cluster_resources())
except Exception as exc:
    print("refused", type(exc).__name__, str(exc).splitlines()[0] if str(exc) else "")
    sys.exit(3)
"""


def test_a_client_without_the_token_is_refused_by_the_ray_the_project_starts(tmp_path):
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True, start_new_session=True)
    try:
        address = driver.stdout.readline().strip()
        assert ":" in address, "the driver did not start Ray"
        stranger = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        stranger |= {"HOME": str(tmp_path), "RAY_AUTH_MODE": "disabled"}  # no token file, no token sent
        client = subprocess.run([sys.executable, "-c", CLIENT, address], env=stranger, capture_output=True,
                                text=True, timeout=150)
        assert client.returncode != 0 and "joined" not in client.stdout, client.stdout + client.stderr
    finally:  # Ctrl-C: the driver exits and shuts down the Ray it started (its whole process group, failing that)
        driver.send_signal(signal.SIGINT)
        try:
            driver.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()


def test_a_listener_that_is_not_ray_is_refused_within_ten_seconds(tmp_path):
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def answer():
        for _ in range(4):
            try:
                conn, _ = server.accept()
            except OSError:
                return
            with conn:
                conn.recv(1024)
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")

    threading.Thread(target=answer, daemon=True).start()
    start = time.monotonic()
    code = ("import sys; from hybridgrasp.cli import main; sys.exit(main(sys.argv[1:]))")
    result = subprocess.run([sys.executable, "-c", code, "collect", "--episodes", "1", "--backend", "ray",
                             "--ray-address", f"127.0.0.1:{port}", "--no-progress", "--out", str(tmp_path / "x.mcap")],
                            capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - start
    server.close()
    assert result.returncode == 2 and "not Ray's GCS" in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1 and elapsed < 10
    assert not (tmp_path / "x.mcap").exists()
