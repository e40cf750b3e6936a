"""`objects import`: a user's meshes become an object set every --objects reads; a bad mesh writes nothing."""

from pathlib import Path

import numpy as np
import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.sim._bullet import pybullet_data_path
from hybridgrasp.sim.mesh_import import import_meshes

trimesh = pytest.importorskip("trimesh")
BUNNY = Path(pybullet_data_path()) / "bunny.obj"


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


@pytest.fixture
def meshes(tmp_path):
    """A closed capsule in millimetres (STL), an open box in metres (OBJ), a metre-unit GLB."""
    folder = tmp_path / "meshes"
    folder.mkdir()
    capsule = trimesh.creation.capsule(height=90.0, radius=18.0)  # mm: 126 mm long, 36 mm thick
    capsule.export(folder / "pen_holder.stl")
    box = trimesh.creation.box((0.06, 0.04, 0.03))
    box.update_faces(np.arange(len(box.faces)) > 1)  # two triangles gone: open
    box.export(folder / "open_box.obj")
    trimesh.creation.icosphere(subdivisions=2, radius=0.03).export(folder / "ball.glb")
    return folder


@pytest.mark.slow
def test_meshes_in_three_formats_become_a_set_the_simulator_drops_and_grasps(meshes, tmp_path):
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.sim.objects import load_object_set

    out = tmp_path / "mine"
    # the bunny has no unit that can be told: it is refused, and with it the whole call
    with pytest.raises(UserError, match="cannot tell its units"):
        import_meshes([str(meshes / "pen_holder.stl"), str(BUNNY)], out)
    assert leftovers(out) == []
    rows = {r["name"]: r for r in import_meshes([str(meshes / "pen_holder.stl"), str(meshes / "ball.glb")], out)}
    assert rows["pen_holder"]["units"] == "mm" and rows["ball"]["units"] == "m"  # told from the size; declared
    assert rows["pen_holder"]["size"][0] == pytest.approx(0.126, abs=1e-3)
    volume = np.pi * 0.018 ** 2 * 0.09 + 4 / 3 * np.pi * 0.018 ** 3
    assert rows["pen_holder"]["mass"] == pytest.approx(500 * volume, rel=0.02)
    assert main(["objects", "import", str(BUNNY), "--scale", "0.08", "--name", "bunny", "--out", str(out)]) == 0
    assert leftovers(out) == ["ball", "bunny", "pen_holder"]  # no staging folder left
    for name in ("ball", "bunny", "pen_holder"):
        assert {p.name for p in (out / name).iterdir()} == {"visual.obj", "collision_vhacd.obj", "model.urdf"}
    assert sorted(o.name for o in load_object_set(str(out)).objects) == ["ball", "bunny", "pen_holder"]
    log = tmp_path / "mine.mcap"
    assert main(["collect", "--policy", "heuristic", "--objects", str(out), "--episodes", "6", "--out", str(log),
                 "--no-progress"]) == 0
    episodes = list(read_episodes(log))
    grasped = {e.objects[0] for e in episodes if e.successes}
    assert len(episodes) == 6 and grasped and grasped <= {"ball", "bunny", "pen_holder"}


def test_a_bad_mesh_is_one_line_exit_2_and_nothing_written(meshes, tmp_path, capsys):
    out = tmp_path / "out"
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\nv 0 0 0\n")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    huge = tmp_path / "crate.stl"
    trimesh.creation.box((10.0, 0.5, 0.5)).export(huge)  # 10 units: a 10 m crate or a 1 cm bolt? refused
    wide = tmp_path / "drum.stl"
    trimesh.creation.cylinder(radius=0.1, height=0.12).export(wide)  # 20 cm across: wider than the open jaws
    cases = [([str(empty)], "empty"), ([str(nan)], "not finite"), ([str(huge)], "cannot tell its units"),
             ([str(huge), "--units", "m"], "longer than the bin"), ([str(wide)], "wider than the open jaws"),
             ([str(meshes / "open_box.obj")], "not closed"), ([str(tmp_path / "nope.obj")], "does not exist"),
             ([str(meshes / "pen_holder.stl"), "--units", "furlong"], "--units must be"),
             ([str(meshes / "pen_holder.stl"), "--scale", "-1"], "--scale must be"),
             ([str(meshes), "--name", "x"], "names one object"),
             (["ycb:paper", str(meshes)], "not both")]
    for args, message in cases:
        assert main(["objects", "import", *args, "--out", str(out)]) == 2, args
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err, (args, err)
    assert leftovers(out) == []


def test_an_object_already_there_is_never_overwritten(meshes, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "pen_holder").mkdir(parents=True)
    (out / "pen_holder" / "model.urdf").write_text("<robot name='mine'/>")
    assert main(["objects", "import", str(meshes / "pen_holder.stl"), "--out", str(out)]) == 2
    assert "nothing overwritten" in capsys.readouterr().err
    assert (out / "pen_holder" / "model.urdf").read_text() == "<robot name='mine'/>"
    assert leftovers(out) == ["pen_holder"]
