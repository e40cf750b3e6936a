"""``hybridgrasp objects import``: a user's meshes (OBJ, STL, PLY, GLB, glTF, OFF) as an object set.

Each mesh becomes ``<out>/<name>/`` holding ``visual.obj`` (the mesh in metres), ``collision_vhacd.obj`` (pybullet's
V-HACD convex decomposition, as for the YCB objects) and ``model.urdf`` (mass and inertia from the closed mesh
at a density, or a given mass), the layout every ``--objects DIR`` reads. trimesh reads the files (the optional
``mesh`` extra). Every mesh is checked before anything is written (closed, finite, of a size the bin and the
gripper allow, in units that can be told), all objects are built in a staging folder, and only when every one
loaded in pybullet are they moved into ``out``: a bad mesh leaves nothing behind.
"""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError
from hybridgrasp.sim.ycb import DENSITY, object_urdf

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
"""Metres per unit of the file's coordinates."""
SMALLEST = 0.01
"""Shortest longest side of an object, in metres: smaller ones fall between the jaws' fingertips unseen."""
THINNEST = 0.001
"""Thinnest shortest side, in metres."""


@dataclass(frozen=True)
class Limits:
    """What the bin and the gripper allow: the longest side must lie inside the bin's grasp area, the shortest
    side must fit between the open jaws."""

    longest: float
    opening: float

    @classmethod
    def of(cls, sim) -> Limits:
        scene = sim.scene
        return cls(longest=scene.bin_size - 2 * scene.grasp_margin, opening=sim.gripper.max_opening)


@dataclass(frozen=True)
class ImportedObject:
    name: str
    source: Path
    mesh: object  # trimesh.Trimesh, in metres, centred on its centre of mass
    units: str
    scale: float
    mass: float
    mass_source: str
    inertia: np.ndarray  # 3 x 3 about the centre of mass, kg m^2

    def row(self) -> dict:
        return {"name": self.name, "source": str(self.source), "units": self.units, "scale": self.scale,
                "mass": round(self.mass, 4), "mass_source": self.mass_source,
                "size": [round(float(x), 4) for x in sorted(self.mesh.extents, reverse=True)]}


def mesh_files(sources: list[str]) -> list[Path]:
    """The mesh files named or held (one level deep) by the sources, in order."""
    files = []
    for source in sources:
        path = Path(source)
        if path.is_dir():
            inside = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
            if not inside:
                raise UserError(f"{path} holds no mesh ({', '.join(MESH_SUFFIXES)})")
            files += inside
        elif path.is_file():
            if path.suffix.lower() not in MESH_SUFFIXES:
                raise UserError(f"{path}: not a mesh file trimesh reads here ({', '.join(MESH_SUFFIXES)})")
            files.append(path)
        else:
            raise UserError(f"{path} does not exist")
    return files


def object_name(path: Path) -> str:
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", path.stem).strip("_")
    if not name:
        raise UserError(f"{path}: cannot make an object name from its file name; rename it")
    return name


def _trimesh():
    try:
        import trimesh
    except ImportError:
        raise UserError("objects import reads meshes with trimesh: pip install 'hybridgrasp[mesh]'") from None
    return trimesh


def load_mesh(path: Path):
    """The file as one triangle mesh (a scene's geometries concatenated), checked for faces and finite vertices."""
    trimesh = _trimesh()
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for a malformed file
        raise UserError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UserError(f"{path}: the mesh is empty (no triangles)")
    if not np.isfinite(mesh.vertices).all():
        raise UserError(f"{path}: the mesh has vertices that are not finite numbers")
    mesh.process(validate=True)  # merge duplicate vertices, drop degenerate faces: what closedness is judged on
    if len(mesh.faces) == 0:
        raise UserError(f"{path}: the mesh is empty (only degenerate triangles)")
    return mesh


def resolve_units(path: Path, mesh, units: str, scale: float | None) -> tuple[str, float]:
    """The unit of the file's coordinates and the factor to metres (the unit's times ``scale``).

    ``auto``: the unit the file declares (glTF and GLB are metres by their specification); else, with ``scale``
    given, metres; else metres when the longest side is 2-50 cm as metres, millimetres when it is 20-500 as
    millimetres; anything else is refused: a mesh of 2 units could be a 2 m crate or a 2 cm bolt.
    """
    longest = float(max(mesh.extents))
    if units == "auto":
        declared = getattr(mesh, "units", None) or ("m" if path.suffix.lower() in (".glb", ".gltf") else None)
        if declared is not None:
            units = {"meters": "m", "meter": "m", "millimeters": "mm", "centimeters": "cm", "inches": "in"}.get(
                str(declared).lower(), str(declared).lower())
            if units not in UNITS:
                raise UserError(f"{path}: the file declares units {declared!r}; give --units m|cm|mm|in")
        elif scale is not None:
            units = "m"
        elif 0.02 <= longest <= 0.5:
            units = "m"
        elif 20 <= longest <= 500:
            units = "mm"
        else:
            raise UserError(f"{path}: cannot tell its units (its longest side is {longest:g} units, which is no "
                            f"graspable size in metres or millimetres); give --units m|cm|mm|in or --scale")
    elif units not in UNITS:
        raise UserError(f"--units must be auto, {', '.join(UNITS)}; got {units!r}")
    return units, UNITS[units] * (1.0 if scale is None else scale)


def check_size(path: Path, mesh, limits: Limits) -> None:
    """Refuse a mesh (already in metres) that the bin or the gripper cannot take."""
    extents = sorted(mesh.bounding_box_oriented.primitive.extents)
    longest, shortest = float(extents[-1]), float(extents[0])
    if longest > limits.longest:
        raise UserError(f"{path}: {100 * longest:.1f} cm long, longer than the bin's grasp area "
                        f"({100 * limits.longest:.0f} cm); wrong units? give --units or --scale")
    if longest < SMALLEST:
        raise UserError(f"{path}: only {1000 * longest:.1f} mm long; wrong units? give --units or --scale")
    if shortest < THINNEST:
        raise UserError(f"{path}: its thinnest side is {1000 * shortest:.2f} mm, too thin for the depth image to "
                        f"show; wrong units? give --units or --scale")
    if shortest > limits.opening:
        raise UserError(f"{path}: its thinnest side is {100 * shortest:.1f} cm, wider than the open jaws "
                        f"({100 * limits.opening:.1f} cm): no grasp can close on it")


def prepare_object(path: Path, units: str, scale: float | None, density: float, mass: float | None,
                   limits: Limits, name: str | None = None) -> ImportedObject:
    """Read, scale and check one mesh, and find its mass properties (nothing written)."""
    mesh = load_mesh(path)
    units, factor = resolve_units(path, mesh, units, scale)
    mesh.apply_scale(factor)
    check_size(path, mesh, limits)
    if mesh.is_volume:
        body, source = mesh, f"{density:g} kg/m^3 x the closed mesh's volume"
    elif mass is not None:
        body, source = mesh.convex_hull, "given; inertia of its convex hull"
    else:
        raise UserError(f"{path}: the mesh is not closed (not watertight, or not one consistent volume), so it "
                        f"has no volume to weigh: repair it (e.g. in MeshLab or Blender) or give --mass")
    body = body.copy()
    body.density = density
    com = np.array(body.center_mass)
    inertia = np.array(body.moment_inertia)
    if mass is not None:
        inertia *= mass / body.mass
        source = "given" if mesh.is_volume else source
    else:
        mass = float(body.mass)
    mesh.apply_translation(-com)
    return ImportedObject(name or object_name(path), path, mesh, units, factor if scale is not None else 1.0,
                          float(mass), source, inertia)


def urdf_text(obj: ImportedObject) -> str:
    comment = (f'"{obj.name}" from {obj.source.name}, made by hybridgrasp objects import ({obj.units}, scale '
               f"{obj.scale:g}).\n     Mass: {obj.mass_source}.")
    return object_urdf(obj.name, comment, obj.mass, (0.0, 0.0, 0.0), obj.inertia, "visual.obj")


def build(obj: ImportedObject, folder: Path) -> None:
    """Write the object's three files into ``folder`` and check that pybullet loads them."""
    from hybridgrasp.sim._bullet import connect, pb, quiet_stdout

    folder.mkdir()
    visual = folder / "visual.obj"
    obj.mesh.export(str(visual), file_type="obj", include_normals=False, include_texture=False)
    hulls = folder / "collision_vhacd.obj"
    with quiet_stdout():
        pb.vhacd(str(visual), str(hulls), str(folder / "vhacd.log"))
    (folder / "vhacd.log").unlink(missing_ok=True)
    if not hulls.is_file() or hulls.stat().st_size == 0:
        raise UserError(f"{obj.source}: V-HACD made no collision mesh")
    (folder / "model.urdf").write_text(urdf_text(obj))
    client = connect()
    try:
        client.loadURDF(str(folder / "model.urdf"))
    except Exception as exc:  # pybullet raises a bare error for a URDF it cannot load
        raise UserError(f"{obj.source}: pybullet cannot load the object made from it ({exc})") from None
    finally:
        client.disconnect()


def import_meshes(sources: list[str], out: Path, *, units: str = "auto", scale: float | None = None,
                  density: float = DENSITY, mass: float | None = None, name: str | None = None,
                  limits: Limits | None = None) -> list[dict]:
    """Import every mesh the sources name into ``out`` (all of them, or none)."""
    from hybridgrasp.sim.config import SimConfig

    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise UserError(f"--scale must be a positive number, got {scale}")
    if not (np.isfinite(density) and density > 0):
        raise UserError(f"--density must be a positive number of kg/m^3, got {density}")
    if mass is not None and not (np.isfinite(mass) and mass > 0):
        raise UserError(f"--mass must be a positive number of kg, got {mass}")
    files = mesh_files(sources)
    if name is not None and len(files) != 1:
        raise UserError(f"--name names one object; the sources hold {len(files)} meshes")
    limits = limits or Limits.of(SimConfig())
    objects = [prepare_object(f, units, scale, density, mass, limits, name) for f in files]
    names = [o.name for o in objects]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise UserError(f"two meshes would both be named {twice[0]!r}; import them one by one with --name")
    for o in objects:
        if (out / o.name).exists():
            raise UserError(f"{out / o.name} exists: nothing overwritten (another --out, or --name)")
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out, prefix=".import.") as tmp:
        for o in objects:
            build(o, Path(tmp) / o.name)
        for o in objects:
            os.replace(Path(tmp) / o.name, out / o.name)
    return [o.row() for o in objects]


__all__ = ["ImportedObject", "Limits", "import_meshes"]
