"""``viz --web``: the Rerun web viewer and a recording, served over HTTP for a browser on any machine.

The viewer and the recording's gRPC proxy are the ``rerun`` binary that ships in the rerun-sdk wheel
(``rerun --serve-web``), bound to ``--bind`` (127.0.0.1 by default: reach it from your own machine through
``ssh -L``). It runs until Ctrl-C and leaves no process behind.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

from hybridgrasp.errors import UserError

START_SECONDS = 30.0


def rerun_binary() -> Path:
    """The ``rerun`` executable bundled with rerun-sdk (the viz extra)."""
    spec = importlib.util.find_spec("rerun_cli")
    path = Path(spec.origin).parent / "rerun" if spec and spec.origin else None
    if path is None or not path.is_file():
        raise UserError("viz --web needs the rerun viewer: pip install -e '.[viz]' (rerun-sdk)")
    return path


def check_free(bind: str, port: int) -> None:
    """A one-line error unless ``port`` can be listened on at ``bind``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a closed viewer's TIME_WAIT is no obstacle
        try:
            s.bind((bind, port))
        except OSError as exc:
            raise UserError(f"port {port} on {bind} is in use or not allowed ({exc.strerror}): choose another "
                            "with --port") from None


def viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    host = "127.0.0.1" if bind in ("127.0.0.1", "0.0.0.0", "localhost") else bind
    source = urllib.parse.quote(f"rerun+http://{host}:{grpc_port}/proxy", safe="")
    return f"http://{host}:{web_port}/?url={source}"


def _wait_listening(process: subprocess.Popen, bind: str, port: int, log: Path) -> None:
    host = "127.0.0.1" if bind == "0.0.0.0" else bind
    deadline = time.monotonic() + START_SECONDS
    while time.monotonic() < deadline:
        if process.poll() is not None:
            lines = log.read_text(errors="replace").strip().splitlines()
            raise UserError(f"the rerun web viewer stopped at start: {lines[-1] if lines else 'no output'}")
        with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.5):
            return
        time.sleep(0.2)
    raise UserError(f"the rerun web viewer did not listen on {bind}:{port} within {START_SECONDS:.0f} s")


def stop(process: subprocess.Popen) -> None:
    """Stop the viewer's process group (it may have children of its own) and wait for it."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def start(rrds: list[Path], bind: str, port: int, log: Path) -> tuple[subprocess.Popen, str]:
    """Serve recordings: the web viewer on ``port``, its gRPC proxy on ``port + 1``; the process and the URL."""
    binary = rerun_binary()
    for p in (port, port + 1):
        check_free(bind, p)
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [str(binary), "--serve-web", "--bind", bind, "--web-viewer-port", str(port), "--port", str(port + 1),
             *map(str, rrds)], stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_listening(process, bind, port, log)
    except BaseException:
        stop(process)
        raise
    return process, viewer_url(bind, port, port + 1)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def serve(rrds: list[Path], bind: str, port: int, log: Path) -> dict:
    """Serve until Ctrl-C or SIGTERM (or the viewer exits), printing where to point a browser."""
    process, url = start(rrds, bind, port, log)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    print(f"viz --web: open {url}\n  from another machine: ssh -L {port}:localhost:{port} -L {port + 1}:localhost:"
          f"{port + 1} USER@THIS_HOST, then open the same address there\n  Ctrl-C stops the viewer", flush=True)
    try:
        while process.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        stop(process)
        signal.signal(signal.SIGTERM, previous)
    print("viz --web: stopped", file=sys.stderr, flush=True)
    return {"url": url, "port": port, "grpc_port": port + 1, "bind": bind}
