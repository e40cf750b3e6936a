"""`viz --web` in a real browser: headless Chromium driven over the DevTools protocol opens the served viewer,
and the screenshot it takes shows the recording (the depth view's title read back by OCR)."""

import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np
import pytest

from hybridgrasp.collect.stage import CollectConfig, collect
from hybridgrasp.sim import SceneConfig, SimConfig

pytestmark = pytest.mark.slow
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TESSERACT = shutil.which("tesseract")


def free_port_pair() -> int:
    """A port p with p and p + 1 free on 127.0.0.1."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port < 65000 and all(_free(p) for p in (port, port + 1)):
            return port
    raise RuntimeError("no free port pair")


def _free(port: int) -> bool:
    """Nothing listens on the port (connections refused)."""
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    except OSError:
        return True
    return False


def hybridgrasp(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hybridgrasp.cli", *args], capture_output=True, text=True,
                          timeout=120, **kw)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("web") / "h.mcap"
    collect(CollectConfig(out=path, policy="heuristic", episodes=3, seed=2, progress=False,
                          sim=SimConfig(scene=SceneConfig(image_size=64))))
    return path


@pytest.fixture(scope="module")
def server(log):
    """`viz LOG --web` in its own process, started once for the module and stopped with Ctrl-C (SIGINT)."""
    port = free_port_pair()
    proc = subprocess.Popen([sys.executable, "-m", "hybridgrasp.cli", "viz", str(log), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "open http://127.0.0.1:" in line, line + proc.stderr.read()
        yield port, line.split("open ", 1)[1].strip()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
        assert _free(port) and _free(port + 1)  # the viewer went with it: nothing left listening


class DevTools:
    """Headless Chromium and one page, driven over the DevTools protocol's WebSocket."""

    def __init__(self, profile: str) -> None:
        import websocket

        self.port = free_port_pair()
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
             # every host name but 127.0.0.1 fails to resolve: the page cannot reach beyond this machine
             "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
             f"--remote-debugging-port={self.port}", "--remote-allow-origins=*", "--window-size=1400,900",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        pages = self._pages()
        self.ws = websocket.create_connection(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"],
                                              timeout=30)
        self.calls = 0

    def _pages(self) -> list:
        for _ in range(100):
            try:
                return json.load(urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json", timeout=2))
            except OSError:
                time.sleep(0.2)
        raise RuntimeError("Chromium's DevTools endpoint did not come up")

    def call(self, method: str, **params) -> dict:
        self.calls += 1
        self.ws.send(json.dumps({"id": self.calls, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.calls:
                return message["result"]

    def close(self) -> None:
        self.ws.close()
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait()


def _ocr(png: bytes, tmp_path) -> str:
    path = tmp_path / "shot.png"
    path.write_bytes(png)
    return subprocess.run([TESSERACT, str(path), "-"], capture_output=True, text=True, timeout=60).stdout


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (Debian's chromium package; .ci/run installs it)")
@pytest.mark.skipif(TESSERACT is None, reason="no tesseract to read the view titles (.ci/run installs it)")
def test_the_web_viewer_shows_the_recording_in_a_browser(server, tmp_path):
    from PIL import Image

    port, url = server
    browser = DevTools(tempfile.mkdtemp(dir=tmp_path))
    try:
        browser.call("Page.enable")
        browser.call("Page.navigate", url=url)
        text, png = "", b""
        wanted = ("depth and planned grasp", "position probability", "episode")
        for _ in range(45):  # the viewer loads its wasm, then streams the recording from the gRPC proxy; on a
            time.sleep(2)    # busy machine one view's title can show before the others have loaded
            png = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
            text = _ocr(png, tmp_path)
            if all(w in text for w in wanted):
                break
        title = browser.call("Runtime.evaluate", expression="document.title")["result"]["value"]
    finally:
        browser.close()
    assert title == "Rerun Viewer"
    assert "depth and planned grasp" in text, text  # the blueprint's title of the depth view
    assert "position probability" in text and "episode" in text
    shutil.copy(tmp_path / "shot.png", os.environ.get("HYBRIDGRASP_WEB_SHOT", tmp_path / "kept.png"))
    image = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB"))
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 200  # a rendered scene, not a blank page


def test_a_port_in_use_is_a_one_line_error(server, log):
    port, _ = server
    result = hybridgrasp("viz", str(log), "--web", "--port", str(port))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert f"port {port}" in result.stderr and "in use" in result.stderr


def test_bad_logs_are_one_line_errors(tmp_path):
    from hybridgrasp.logs import LogWriter

    (tmp_path / "notes.mcap").write_text("not a log")
    empty = tmp_path / "empty.mcap"
    LogWriter(empty, SimConfig(), {}).close()
    port = str(free_port_pair())
    for path, message in ((tmp_path / "notes.mcap", "not an MCAP file"), (empty, "no episodes to replay"),
                          (tmp_path / "absent.mcap", "does not exist")):
        result = hybridgrasp("viz", str(path), "--web", "--port", port)
        assert result.returncode == 2 and message in result.stderr and result.stderr.count("\n") == 1, result.stderr


def test_a_saved_recording_is_served_as_it_is_and_stops_cleanly(log, tmp_path):
    """`viz --web FILE.rrd` (a `train --rerun` or `viz --save` recording): served, then SIGTERM stops both
    processes; an .rrd without --web is refused."""
    rrd = tmp_path / "r.rrd"
    assert hybridgrasp("viz", str(log), "--save", str(rrd)).returncode == 0
    assert "with --web alone" in hybridgrasp("viz", str(rrd), "--save", str(tmp_path / "x.rrd")).stderr
    port = free_port_pair()
    proc = subprocess.Popen([sys.executable, "-m", "hybridgrasp.cli", "viz", str(rrd), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "open http" in proc.stdout.readline()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as page:
        assert b"Rerun" in page.read()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    assert _free(port) and _free(port + 1)


def test_viz_compare_serves_its_recording_too(log):
    port = free_port_pair()
    proc = subprocess.Popen([sys.executable, "-m", "hybridgrasp.cli", "viz", "compare", str(log), str(log), "--web",
                             "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert f"open http://127.0.0.1:{port}/" in proc.stdout.readline()
    assert not _free(port + 1)  # the recording's gRPC proxy
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0 and _free(port) and _free(port + 1)


def _listening(pids: set[int]) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets the processes ``pids`` listen on, IPv4 and IPv6, from /proc."""
    import ipaddress
    import os

    inodes = set()
    for pid in pids:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(table).read().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # LISTEN
                host, port = fields[1].split(":")
                raw = bytes.fromhex(host)
                packed = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                found.add((str(ipaddress.ip_address(packed)), int(port, 16)))
    return found


def _family(pid: int) -> set[int]:
    import subprocess as sp

    out = sp.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True).stdout.split()
    children, family = {}, {pid}
    for child, parent in zip(out[::2], out[1::2], strict=True):
        children.setdefault(int(parent), []).append(int(child))
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            family.add(c)
            todo.append(c)
    return family


@pytest.mark.parametrize("mode", ["--serve", "--web"])
def test_each_serving_mode_listens_on_loopback_only_and_stays_up_until_stopped(log, mode):
    import signal
    import time

    port = free_port_pair()
    proc = subprocess.Popen([sys.executable, "-m", "hybridgrasp.cli", "viz", str(log), mode, "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "127.0.0.1" in line, line + proc.stderr.read()
        time.sleep(2)
        assert proc.poll() is None  # still serving
        sockets = _listening(_family(proc.pid))
        assert sockets and all(address == "127.0.0.1" for address, _ in sockets), sockets
        assert port in {p for _, p in sockets}
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
