from pathlib import Path

import pytest

from hybridgrasp.errors import UserError
from hybridgrasp.sim.objects import BUILTIN_OBJECTS, load_object_set


def test_builtin_set_ships_inside_pybullet():
    objects = load_object_set("builtin")
    assert objects.names == tuple(BUILTIN_OBJECTS)
    assert all(spec.urdf.is_file() for spec in objects.objects)


def test_directory_set_lists_each_model(objects):
    loaded = load_object_set(objects)
    assert len(loaded.objects) >= 1
    if objects != "builtin":
        assert set(loaded.names) == {"banana", "clamp", "hammer", "pear", "power_drill", "scissors",
                                     "strawberry", "tennis_ball"}


def test_missing_directory_is_one_line_error_naming_path_and_layout(tmp_path):
    with pytest.raises(UserError, match=r"does not exist.*<name>/model.urdf") as info:
        load_object_set(tmp_path / "absent")
    assert str(tmp_path / "absent") in str(info.value) and "\n" not in str(info.value)


def test_empty_directory_is_an_error(tmp_path):
    (tmp_path / "thing").mkdir()
    with pytest.raises(UserError, match="holds no objects"):
        load_object_set(tmp_path)


def test_malformed_urdf_is_an_error(tmp_path):
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "model.urdf").write_text("<robot><link")
    with pytest.raises(UserError, match=r"malformed object file .*broken"):
        load_object_set(tmp_path)


def test_unknown_object_name_is_an_error():
    with pytest.raises(UserError, match="not in the object set"):
        load_object_set("builtin").by_name("unicorn")


def test_file_instead_of_directory_is_an_error(tmp_path: Path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(UserError, match="is a file, not a folder"):
        load_object_set(f)


BOX_OBJ = "\n".join(f"v {x} {y} {z}" for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)) + "\n"


def _box_urdf(folder: Path, geometry: str, rpy: str = "0 0 0", com: str = "0.01 -0.02 0") -> Path:
    """An object whose collision shape is ``geometry`` turned by ``rpy`` and centred on (0.01, -0.02, 0)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "box.obj").write_text(BOX_OBJ)
    path = folder / "model.urdf"
    path.write_text(f"""<robot name="b"><link name="base"><inertial><origin xyz="{com}"/><mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
      <collision><origin rpy="{rpy}" xyz="0.01 -0.02 0"/><geometry>{geometry}</geometry></collision>
      </link></robot>""")
    return path


@pytest.mark.parametrize("geometry", ['<mesh filename="box.obj" scale="0.1 0.05 0.02"/>',
                                      '<box size="0.1 0.05 0.02"/>'])
@pytest.mark.parametrize("rpy", ["0 0 0", "1.5707963 0 0", "0.3 1.1 -0.7"])
def test_a_box_of_known_size_lies_on_its_largest_face(tmp_path, geometry, rpy):
    """A 10 x 5 x 2 cm box, however its URDF turns it, rests on its 10 x 5 face: 10 x 5 x 2 cm."""
    from hybridgrasp.sim.extent import object_size

    size = object_size(_box_urdf(tmp_path / "b", geometry, rpy))
    assert size.as_list() == pytest.approx([0.10, 0.05, 0.02], abs=1e-6)


def test_the_resting_face_is_the_one_that_holds_the_centre_of_mass_lowest(tmp_path):
    """A tall 2 x 2 x 10 cm column lies down (centre of mass 1 cm up, not 5); a 10 x 5 x 2 cm box whose
    centre of mass sits 5 mm from a 10 x 2 cm face rests on that face; a sphere anywhere."""
    from hybridgrasp.sim.extent import object_size

    column = object_size(_box_urdf(tmp_path / "c", '<box size="0.02 0.02 0.1"/>'))
    assert column.as_list() == pytest.approx([0.10, 0.02, 0.02], abs=1e-6)
    offset = object_size(_box_urdf(tmp_path / "o", '<box size="0.1 0.05 0.02"/>', com="0.01 -0.0 0"))
    assert offset.as_list() == pytest.approx([0.10, 0.02, 0.05], abs=1e-6)
    sphere = object_size(_box_urdf(tmp_path / "s", '<sphere radius="0.03"/>'))
    assert sphere.as_list() == pytest.approx([0.06, 0.06, 0.06], abs=2e-3)


def test_objects_list_reports_the_resting_size(tmp_path):
    from hybridgrasp.sim.objects_cli import object_rows

    _box_urdf(tmp_path / "set" / "brick", '<mesh filename="box.obj" scale="0.02 0.1 0.05"/>', "0 0.4 0")
    (row,) = object_rows(str(tmp_path / "set"))
    assert row["name"] == "brick" and row["size"] == pytest.approx([0.10, 0.05, 0.02], abs=1e-4)
    builtin = {r["name"]: r["size"] for r in object_rows("builtin")}
    assert builtin["cube"] == pytest.approx([0.05, 0.05, 0.05], abs=1e-4)
    assert builtin["block"] == pytest.approx([0.10, 0.018, 0.018], abs=1e-4)


def test_the_random_sets_are_quillens_split_of_pybullets_procedural_objects():
    """random-train and random-test: the 1000 random_urdfs objects, disjoint, 900 and 100, the test set
    exactly the ids ending in 0 (Quillen et al. 2018); left out, the one whose mesh is all NaN (168, a
    training id), and no other mesh is."""
    from pathlib import Path

    from hybridgrasp.sim._bullet import pybullet_data_path
    from hybridgrasp.sim.objects import BROKEN_RANDOM

    train, test = load_object_set("random-train"), load_object_set("random-test")
    assert (len(train.objects), len(test.objects)) == (899, 100)
    assert not set(train.names) & set(test.names)
    assert all(int(n) % 10 == 0 for n in test.names) and not any(int(n) % 10 == 0 for n in train.names)
    assert set(train.names) | set(test.names) | set(BROKEN_RANDOM) == {f"{i:03d}" for i in range(1000)}
    root = Path(pybullet_data_path()) / "random_urdfs"
    nan = {d.name for d in root.iterdir() if d.is_dir() and any(
        "nan" in line for line in (d / f"{d.name}.obj").read_text().splitlines() if line.startswith("v "))}
    assert nan == set(BROKEN_RANDOM)
    assert train.source == "random-train" and all(s.urdf.is_file() for s in test.objects)


def test_an_episode_on_the_random_test_set_drops_one_of_its_objects():
    from hybridgrasp.collect.rollout import RolloutSpec, run_episodes
    from hybridgrasp.sim import SceneConfig, SimConfig

    spec = RolloutSpec("heuristic", "random-test", SimConfig(scene=SceneConfig(image_size=48)), seed=1)
    (episode,) = run_episodes(spec, [0])
    assert episode.object_set == "random-test" and int(episode.objects[0]) % 10 == 0
