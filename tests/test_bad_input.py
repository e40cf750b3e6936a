"""Bad input through the CLI's entry point, table-driven per surface: each case exits 2 with one line on stderr
naming what was wrong, no traceback, and leaves existing files as they were."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from hybridgrasp.cli import main


def snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def refused(argv: list[str], capsys, root: Path, *expect: str) -> None:
    before = snapshot(root)
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err and lines[0].startswith("hybridgrasp: error: ")
    for text in expect:
        assert text in lines[0], lines[0]
    assert snapshot(root) == before


FAST_CASES = {
    # surface: numbers and options
    "a word for a number": (["collect", "--sim.scene.num-objects", "abc"], ["--sim.scene.num-objects", "abc"]),
    "an unknown option": (["collect", "--no-such-option"], ["--no-such-option"]),
    "an out-of-range value": (["collect", "--episodes", "0"], ["episodes"]),
    "a final evaluation on other seeds": (["evaluate", "--final", "--seed-base", "5"], ["--seed-base"]),
    # surface: paths
    "a log that is not there": (["dataset", "pg", "{root}/missing.mcap", "--out", "{root}/pg"], ["missing.mcap"]),
    "an --out under a file": (["collect", "--episodes", "1", "--out", "{root}/file/x.mcap"], ["file", "folder"]),
    "a dataset that is not one": (["train", "ggcnn", "--data", "{root}", "--out", "{root}/run"], ["dataset.json"]),
    # surface: URLs
    "a URL nothing listens at": (["dataset", "pg", "http://127.0.0.1:9/x.mcap", "--out", "{root}/pg"],
                                 ["refused", "127.0.0.1:9"]),
    # surface: checkpoints
    "a missing checkpoint": (["evaluate", "--policy", "ggcnn={root}/none", "--out", "{root}/ev"], ["none"]),
    "a checkpoint of another kind": (["evaluate", "--policy", "equi={root}/ggcnn-like", "--trials", "1",
                                      "--seeds", "1", "--out", "{root}/ev"], ["not 'equi'"]),
    "an unknown planner": (["collect", "--policy", "no-such", "--out", "{root}/x.mcap"], ["no-such"]),
    # surface: logs
    "a corrupt log": (["logs", "info", "{root}/corrupt.mcap"], ["corrupt.mcap"]),
    # surface: object sets and meshes
    "an object set that is a file": (["collect", "--objects", "{root}/file", "--out", "{root}/x.mcap"],
                                     ["is a file"]),
    "an object set with no objects": (["collect", "--objects", "{root}/emptyset", "--out", "{root}/x.mcap"],
                                      ["holds no objects"]),
    "a mesh with no triangles": (["objects", "import", "{root}/empty.obj", "--out", "{root}/set"], ["empty"]),
    "a mesh of no unit that can be told": (["objects", "import", "{root}/crate.obj", "--out", "{root}/set"],
                                           ["cannot tell its units", "--units"]),
    "a 10 m mesh": (["objects", "import", "{root}/crate.obj", "--units", "m", "--out", "{root}/set"],
                    ["longer than the bin"]),
    # surface: plan, camera files, weights by URL
    "a depth image that is not there": (["plan", "{root}/none.png"], ["none.png", "does not exist"]),
    "an 8-bit depth image": (["plan", "{root}/d8.png"], ["16-bit"]),
    "a camera file that is not JSON": (["plan", "{root}/d16.png", "--camera", "{root}/file"], ["not valid JSON"]),
    "a camera whose K is short": (["plan", "{root}/d16.png", "--camera", "{root}/short-k.json"],
                                  ["K must be 9 finite numbers"]),
    "weights at a URL nothing listens at": (["plan", "{root}/d16.png", "--policy", "equi=http://127.0.0.1:9/w"],
                                            ["refused", "127.0.0.1:9"]),
    "weights whose SHA-256 is not the pinned one": (["plan", "{root}/d16.png", "--policy",
                                                     "equi={shipped}#sha256=" + "a" * 64], ["not the pinned"]),
}


@pytest.fixture
def root(tmp_path):
    (tmp_path / "file").write_text("a file")
    (tmp_path / "corrupt.mcap").write_bytes(b"this is no MCAP file at all" * 4)
    (tmp_path / "ggcnn-like").mkdir()
    (tmp_path / "ggcnn-like" / "config.json").write_text(json.dumps({"architecture": "ggcnn"}))
    (tmp_path / "ggcnn-like" / "model.safetensors").write_bytes(b"")
    (tmp_path / "emptyset").mkdir()
    (tmp_path / "empty.obj").write_text("v 0 0 0\n")
    corners = [(x, y, z) for x in (0, 10) for y in (0, 1) for z in (0, 1)]  # a closed box 10 units long
    faces = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2), (3, 4, 8), (3, 8, 7), (1, 3, 7),
             (1, 7, 5), (2, 6, 8), (2, 8, 4)]
    (tmp_path / "crate.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in corners)
                                        + "".join(f"f {a} {b} {c}\n" for a, b, c in faces))
    cv2.imwrite(str(tmp_path / "d8.png"), np.zeros((16, 16), np.uint8))
    cv2.imwrite(str(tmp_path / "d16.png"), np.full((128, 128), 625, np.uint16))
    (tmp_path / "short-k.json").write_text(json.dumps({"width": 640, "height": 480, "K": [1, 2, 3],
                                                       "pose": np.eye(4).ravel().tolist()}))
    return tmp_path


@pytest.mark.parametrize("case", FAST_CASES, ids=list(FAST_CASES))
def test_bad_input_is_one_line_and_changes_nothing(root, capsys, case):
    from hybridgrasp.policies.base import shipped_checkpoint

    argv, expect = FAST_CASES[case]
    names = {"root": root, "shipped": shipped_checkpoint("equi")}
    refused([a.format(**names) for a in argv], capsys, root, *(e.format(**names) for e in expect))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny GGCNN run (checkpointed) and its dataset."""
    root = tmp_path_factory.mktemp("trained")
    assert main(["collect", "--episodes", "6", "--out", str(root / "h.mcap"), "--no-progress",
                 "--sim.scene.image-size", "32"]) == 0
    assert main(["dataset", "ggcnn", str(root / "h.mcap"), "--out", str(root / "data"), "--no-progress"]) == 0
    assert main(["train", "ggcnn", "--data", str(root / "data"), "--out", str(root / "run"), "--epochs", "1",
                 "--channels", "2", "--no-progress"]) == 0
    return root


@pytest.mark.slow
@pytest.mark.parametrize("broken,expect", [("optimizer.safetensors", "optimizer.safetensors"),
                                           ("state.json", "state.json")])
def test_a_corrupt_resume_state_is_one_line_naming_the_file(trained, tmp_path, capsys, broken, expect):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(trained / "run", run)
    (run / broken).write_bytes(b"{ not what it should be")
    refused(["train", "ggcnn", "--data", str(trained / "data"), "--out", str(run), "--epochs", "2", "--channels",
             "2", "--resume", "--no-progress"], capsys, tmp_path, expect)


@pytest.mark.slow
def test_an_existing_dataset_is_not_replaced_silently(trained, capsys):
    refused(["dataset", "ggcnn", str(trained / "h.mcap"), "--out", str(trained / "data"), "--no-progress"], capsys,
            trained, "--overwrite")


@pytest.mark.slow
def test_a_refused_resume_leaves_the_log_and_nothing_beside_it(tmp_path, capsys):
    log = tmp_path / "h.mcap"
    assert main(["collect", "--episodes", "2", "--out", str(log), "--no-progress", "--sim.scene.image-size", "32"]) == 0
    refused(["collect", "--episodes", "3", "--seed", "9", "--resume", "--out", str(log), "--no-progress",
             "--sim.scene.image-size", "32"], capsys, tmp_path, "seed")
    assert not list(tmp_path.glob("*.resume"))
