"""`objects import ycb:SET` against a local HTTP server (never the internet): download, resume, corrupt, 404."""

import http.server
import io
import tarfile
import threading

import numpy as np
import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.policies.base import PlannerContext, make_planner
from hybridgrasp.sim import GraspEnv
from hybridgrasp.sim.objects import load_object_set
from hybridgrasp.sim.ycb import prepare

BOX = (0.04, 0.03, 0.05)


def box_obj(size) -> str:
    """An OBJ of a closed box centred on the origin."""
    hx, hy, hz = (s / 2 for s in size)
    v = [(x, y, z) for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in v]
    lines += [f"f {a} {b} {c}\nf {a} {c} {d}" for a, b, c, d in faces]
    return "\n".join(lines) + "\n"


def archive_bytes(ycb_id: str, with_mesh: bool = True) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        files = {f"{ycb_id}/google_16k/texture_map.png": np.random.default_rng(0).bytes(200_000)}
        if with_mesh:
            files[f"{ycb_id}/google_16k/textured.obj"] = box_obj(BOX).encode()
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


class Server:
    """Serves archives from memory with Range support; can cut the first response short."""

    def __init__(self, files: dict[str, bytes], cut_first: bool = False) -> None:
        self.files, self.cut_first, self.requests = files, cut_first, []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802
                name = self.path.rsplit("/", 1)[-1]
                rng = self.headers.get("Range")
                outer.requests.append((name, rng))
                if name not in outer.files:
                    self.send_error(404)
                    return
                data = outer.files[name]
                start = int(rng.split("=")[1].split("-")[0]) if rng else 0
                self.send_response(206 if rng else 200)
                self.send_header("Content-Length", str(len(data) - start))
                self.end_headers()
                body = data[start:]
                if outer.cut_first and len(outer.requests) == 1:
                    body = body[: len(body) // 2]
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/data/google/"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    made = []

    def start(files, cut_first=False):
        made.append(Server(files, cut_first))
        return made[-1]

    yield start
    for s in made:
        s.close()


def test_prepare_from_http_loads_falls_and_is_grasped(server, tmp_path):
    srv = server({"011_banana_google_16k.tgz": archive_bytes("011_banana")})
    done = prepare(tmp_path / "ycb", "011_banana", srv.url, progress=False)
    assert done == [{"id": "011_banana", "name": "banana", "status": "prepared"}]
    objects = load_object_set(tmp_path / "ycb")  # the same loader as ../shared/ycb
    assert objects.names == ("banana",)
    env = GraspEnv(objects)
    try:
        oracle = make_planner("oracle", PlannerContext(env.camera, env.config.gripper))
        wins = 0
        for seed in range(3):
            depth, info = env.reset(seed=seed)
            assert (info["segmentation"] == 0).sum() > 20  # it fell into the bin and is seen
            assert env.world.object_positions()[0][2] < 0.05  # resting on the floor
            plan = oracle.plan(depth, np.random.default_rng(0), segmentation=info["segmentation"])
            _, reward, *_ = env.step({"position": plan.grasp.index(depth.shape[1]),
                                      "angle": np.array([plan.grasp.angle], np.float32)})
            wins += reward
        assert wins >= 2
    finally:
        env.close()
    assert prepare(tmp_path / "ycb", "011_banana", srv.url, progress=False)[0]["status"] == "exists"


def test_interrupted_download_resumes_with_a_range_request(server, tmp_path):
    srv = server({"011_banana_google_16k.tgz": archive_bytes("011_banana")}, cut_first=True)
    prepare(tmp_path / "ycb", "011_banana", srv.url, progress=False)
    assert (tmp_path / "ycb" / "banana" / "model.urdf").is_file()
    assert srv.requests[0][1] is None and srv.requests[1][1].startswith("bytes=")


def test_corrupt_archive_is_one_line_error_and_writes_nothing(server, tmp_path):
    srv = server({"011_banana_google_16k.tgz": archive_bytes("011_banana")[:5000]})
    with pytest.raises(UserError, match="corrupt") as info:
        prepare(tmp_path / "ycb", "011_banana", srv.url, progress=False)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "ycb" / "banana").exists()
    assert not [p for p in (tmp_path / "ycb").iterdir() if p.name.startswith(".banana")]
    srv2 = server({"011_banana_google_16k.tgz": archive_bytes("011_banana", with_mesh=False)})
    with pytest.raises(UserError, match="textured.obj"):
        prepare(tmp_path / "ycb2", "011_banana", srv2.url, progress=False)


def test_unknown_object_id_is_an_error(server, tmp_path, capsys):
    srv = server({})
    assert main(["objects", "import", "ycb:999_unicorn", "--out", str(tmp_path / "y"), "--from", srv.url,
                 "--no-progress"]) == 2
    assert "404" in capsys.readouterr().err
    assert main(["objects", "import", "ycb:unicorn", "--out", str(tmp_path / "y")]) == 2
    assert "not a YCB object id" in capsys.readouterr().err


def test_prepare_from_a_local_folder(tmp_path):
    (tmp_path / "archives").mkdir()
    (tmp_path / "archives" / "056_tennis_ball_google_16k.tgz").write_bytes(archive_bytes("056_tennis_ball"))
    prepare(tmp_path / "ycb", "056_tennis_ball", str(tmp_path / "archives"), progress=False)
    urdf = (tmp_path / "ycb" / "tennis_ball" / "model.urdf").read_text()
    assert 'mass value="0.0580"' in urdf  # the published mass
