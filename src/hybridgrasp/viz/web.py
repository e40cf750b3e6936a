"""``viz --web``: the Rerun web viewer and a recording, served over HTTP for a browser on any machine.

The viewer and a gRPC proxy are the ``rerun`` binary that ships in the rerun-sdk wheel (``rerun --serve-web``
with no input: a proxy that buffers what it is sent for viewers that connect later), bound to ``--bind``
(127.0.0.1 by default: reach it from your own machine through ``ssh -L``); this process then sends the
recording to the proxy. (Handed an .rrd file instead, rerun 0.41's server spins a core for as long as it
runs; fed by the SDK it idles.) It runs until Ctrl-C and leaves no process behind.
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
    """A one-line error unless ``port`` can be listened on at ``bind`` (IPv4 or IPv6), naming the real cause: an
    address that is not one, one that is not this machine's, or a port in use."""
    import errno

    try:
        family, *_, address = socket.getaddrinfo(bind, port, type=socket.SOCK_STREAM,
                                                  flags=socket.AI_NUMERICHOST)[0]
    except socket.gaierror:
        raise UserError(f"--bind {bind} is not an IP address (give one of this machine's, such as 127.0.0.1, "
                        "::1 or 0.0.0.0)") from None
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a closed viewer's TIME_WAIT is no obstacle
        try:
            s.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                raise UserError(f"--bind {bind} is not an address of this machine") from None
            if exc.errno == errno.EADDRINUSE:
                raise UserError(f"port {port} on {bind} is in use: choose another with --port") from None
            raise UserError(f"cannot listen on {bind} port {port}: {exc.strerror}") from None


def proxy_url(bind: str, grpc_port: int) -> str:
    """Where an SDK (and the viewer) reach the recording's gRPC proxy."""
    return f"rerun+http://{_host(bind)}:{grpc_port}/proxy"


def viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    source = urllib.parse.quote(proxy_url(bind, grpc_port), safe="")
    return f"http://{_host(bind)}:{web_port}/?url={source}"


def _local(bind: str) -> str:
    """The address to connect to a server listening on ``bind``."""
    return {"0.0.0.0": "127.0.0.1", "localhost": "127.0.0.1", "::": "::1"}.get(bind, bind)


def _host(bind: str) -> str:
    """``_local`` as a URL's host (an IPv6 address in brackets)."""
    local = _local(bind)
    return f"[{local}]" if ":" in local else local


def _wait_listening(process: subprocess.Popen, bind: str, ports: tuple[int, ...], log: Path) -> None:
    deadline = time.monotonic() + START_SECONDS
    waiting = list(ports)
    while time.monotonic() < deadline:
        if process.poll() is not None:
            lines = log.read_text(errors="replace").strip().splitlines()
            raise UserError(f"the rerun web viewer stopped at start: {lines[-1] if lines else 'no output'}")
        with contextlib.suppress(OSError), socket.create_connection((_local(bind), waiting[0]), timeout=0.5):
            waiting.pop(0)
            if not waiting:
                return
            continue
        time.sleep(0.2)
    raise UserError(f"the rerun web viewer did not listen on {bind}:{waiting[0]} within {START_SECONDS:.0f} s")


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


def start(bind: str, port: int, log: Path) -> tuple[subprocess.Popen, str]:
    """The web viewer on ``port`` and its gRPC proxy on ``port + 1``, listening; the process and the URL."""
    binary = rerun_binary()
    for p in (port, port + 1):
        check_free(bind, p)
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [str(binary), "--serve-web", "--bind", bind, "--web-viewer-port", str(port), "--port", str(port + 1)],
            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_listening(process, bind, (port, port + 1), log)
    except BaseException:
        stop(process)
        raise
    return process, viewer_url(bind, port, port + 1)


def start_grpc(bind: str, port: int, log: Path) -> tuple[subprocess.Popen, str]:
    """The rerun binary's gRPC server alone (``--serve``) on ``bind:port``, listening; the process and the URL a
    native viewer connects to (the SDK's own ``serve_grpc`` listens on every interface, whatever is asked)."""
    binary = rerun_binary()
    check_free(bind, port)
    with open(log, "wb") as out:
        process = subprocess.Popen([str(binary), "--serve-grpc", "--bind", bind, "--port", str(port)],
                                   stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True)
    try:
        _wait_listening(process, bind, (port,), log)
    except BaseException:
        stop(process)
        raise
    return process, proxy_url(bind, port)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def serve(send, bind: str, port: int, log: Path, web: bool = True) -> dict:
    """Start the web viewer (or, ``web=False``, the gRPC server alone), ``send(proxy_url)`` the recording to it,
    and serve until Ctrl-C or SIGTERM (or the server exits), printing where to connect."""
    previous = signal.signal(signal.SIGTERM, _interrupt)
    grpc = port + 1 if web else port
    process, url = None, viewer_url(bind, port, grpc) if web else proxy_url(bind, port)
    try:  # everything after the viewer starts is inside: an interrupt at any point still stops it
        process, url = start(bind, port, log) if web else start_grpc(bind, port, log)
        send(proxy_url(bind, grpc))
        tunnel = f"-L {port}:localhost:{port} -L {grpc}:localhost:{grpc}" if web else f"-L {port}:localhost:{port}"
        what = f"viz --web: open {url}" if web else f"viz --serve: connect a viewer with `rerun {url}`"
        print(f"{what}\n  from another machine: ssh {tunnel} USER@THIS_HOST, then the same there\n"
              f"  Ctrl-C stops it", flush=True)
        while process.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        if process is not None:
            stop(process)
        signal.signal(signal.SIGTERM, previous)
    print(f"viz --{'web' if web else 'serve'}: stopped", file=sys.stderr, flush=True)
    return {"url": url, "port": port, "grpc_port": grpc, "bind": bind}


def send_rrds(paths: list[Path]):
    """A ``send`` for ``serve``: recordings saved before (``viz --save``, ``train --rerun``), as they are."""
    def send(url: str) -> None:
        import rerun as rr

        rec = rr.RecordingStream("hybridgrasp")
        rec.connect_grpc(url)
        for path in paths:
            rec.log_file_from_path(str(path))
        rec.flush()
        send.recording = rec  # kept alive, and so connected, while the viewer serves

    return send
