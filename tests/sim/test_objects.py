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
    with pytest.raises(UserError, match="does not exist"):
        load_object_set(f)
