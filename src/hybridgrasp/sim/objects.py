"""Object sets: the built-in one shipped inside pybullet's data, or a directory of ``<name>/model.urdf``."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hybridgrasp.errors import UserError
from hybridgrasp.sim._bullet import pybullet_data_path

LAYOUT = "<dir>/<name>/model.urdf"

# Graspable objects that ship inside the pybullet package (pybullet_data), each small enough for 85 mm jaws.
BUILTIN_OBJECTS: dict[str, str] = {
    "duck": "duck_vhacd.urdf",
    "teddy": "teddy_vhacd.urdf",
    "mug": "objects/mug.urdf",
    "jenga": "jenga/jenga.urdf",
    "cube": "cube_small.urdf",
    "sphere": "sphere_small.urdf",
    "lego": "lego/lego.urdf",
    "block": "block.urdf",
}


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object: a name and the URDF that describes it."""

    name: str
    urdf: Path


@dataclass(frozen=True)
class ObjectSet:
    """A named, ordered collection of objects; ``source`` is ``builtin`` or the directory it came from."""

    source: str
    objects: tuple[ObjectSpec, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def by_name(self, name: str) -> ObjectSpec:
        for spec in self.objects:
            if spec.name == name:
                return spec
        raise UserError(f"object {name!r} is not in the object set {self.source} (it holds {', '.join(self.names)})")


RANDOM_SETS = {"random-train": False, "random-test": True}
"""The 1000 procedural objects in pybullet_data/random_urdfs, split as Quillen et al. 2018 (KukaDiverseObjectEnv):
the ids ending in 0 are the test set (100), the rest the training set (899: BROKEN_RANDOM's one is left out)."""


BROKEN_RANDOM = {"168": "every vertex of its mesh is NaN: it has no collision shape and falls through the floor"}
"""random_urdfs objects left out of the random sets, and why (a test finds them in pybullet's data)."""

NAMED_SETS = ("builtin", *RANDOM_SETS)
"""Object sets named rather than found in a directory: they ship inside the pybullet package."""


def random_objects(name: str) -> ObjectSet:
    """``random-train`` or ``random-test``: pybullet's procedural objects on one side of the split."""
    root = Path(pybullet_data_path()) / "random_urdfs"
    test = RANDOM_SETS[name]
    specs = tuple(ObjectSpec(d.name, d / f"{d.name}.urdf") for d in sorted(root.iterdir())
                  if d.is_dir() and d.name.isdigit() and (int(d.name) % 10 == 0) == test
                  and (d / f"{d.name}.urdf").is_file() and d.name not in BROKEN_RANDOM)
    if not specs:
        raise UserError(f"pybullet's data has no random_urdfs objects for {name} (looked in {root})")
    return ObjectSet(name, specs)


def builtin_objects() -> ObjectSet:
    root = Path(pybullet_data_path())
    return ObjectSet("builtin", tuple(ObjectSpec(n, root / rel) for n, rel in BUILTIN_OBJECTS.items()))


def _check_urdf(path: Path) -> None:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise UserError(f"malformed object file {path}: {exc}") from None
    if root.tag != "robot" or root.find("link") is None:
        raise UserError(f"malformed object file {path}: expected a URDF <robot> with a <link>")


SPLITS = ("train", "test")
SPLIT_FILE = "split.json"


def _directory_set(root: Path) -> ObjectSet:
    if not root.is_dir():
        what = "is a file, not a folder" if root.exists() else "does not exist"
        raise UserError(f"object directory {root} {what} (expected builtin or a folder laid out as {LAYOUT})")
    specs = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        urdf = sub / "model.urdf"
        if urdf.is_file():
            _check_urdf(urdf)
            specs.append(ObjectSpec(sub.name, urdf.resolve()))
    if not specs:
        raise UserError(f"object directory {root} holds no objects (expected the layout {LAYOUT})")
    return ObjectSet(str(root.resolve()), tuple(specs))


def _split_set(root: Path, part: str) -> ObjectSet:
    """``DIR:train`` or ``DIR:test``: the objects that ``DIR/split.json`` ({"train": [...], "test": [...]}) puts
    on that side."""
    import json

    whole = _directory_set(root)
    file = root / SPLIT_FILE
    try:
        split = json.loads(file.read_text())
        names = split[part]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise TypeError
    except FileNotFoundError:
        raise UserError(f"--objects {root}:{part} needs {file} ({{\"train\": [names], \"test\": [names]}})") from None
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{file} is not a split: expected {{\"train\": [names], \"test\": [names]}}") from None
    if set(split.get("train", [])) & set(split.get("test", [])):
        raise UserError(f"{file} puts {sorted(set(split['train']) & set(split['test']))[0]!r} on both sides")
    unknown = sorted(set(names) - set(whole.names))
    if unknown:
        raise UserError(f"{file} names {unknown[0]!r}, which is not an object in {root}")
    return ObjectSet(f"{whole.source}:{part}", tuple(o for o in whole.objects if o.name in set(names)))


def load_object_set(objects: str | Path) -> ObjectSet:
    """The object set named ``builtin``, ``random-train`` or ``random-test``, or found in a directory laid out as
    ``<name>/model.urdf``; ``DIR:train`` / ``DIR:test``: one side of the split in ``DIR/split.json``."""
    if str(objects) == "builtin":
        return builtin_objects()
    if str(objects) in RANDOM_SETS:
        return random_objects(str(objects))
    text = str(objects)
    base, _, part = text.rpartition(":")
    if base and part in SPLITS:
        return _split_set(Path(base).expanduser(), part)
    return _directory_set(Path(objects).expanduser())


def object_files(source: str, names: Iterable[str] | None = None) -> set[str]:
    """What identifies the objects of a set (or of the named ones among them): their URDF files, resolved. A set
    that no longer loads (a folder moved away) is identified by its source string alone."""
    try:
        objects = load_object_set(source).objects
    except UserError:
        return {source}
    keep = None if names is None else set(names)
    return {str(Path(o.urdf).resolve()) for o in objects if keep is None or o.name in keep}
