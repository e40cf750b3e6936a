"""``hybridgrasp objects``: import meshes or the YCB objects as an object set, list a set, show one object."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro
from tyro.conf import Positional

from hybridgrasp.config import Validated
from hybridgrasp.sim.config import SimConfig


@dataclass(frozen=True)
class ImportConfig(Validated):
    """Make <out>/<name>/model.urdf (V-HACD collision mesh, mass, inertia) for your own meshes or the YCB objects:
    the layout every --objects DIR reads. Each mesh is checked (closed, its units, that it fits the bin and the
    open jaws) before anything is written; objects already in --out are never overwritten."""

    sources: Positional[tuple[str, ...]]
    """Mesh files (.obj .stl .ply .glb .gltf .off), folders of them (one object a mesh, named by its file), or
    ycb:SET for the YCB objects from the official 16k laser scans, SET being paper (the paper's eight), all, or
    YCB ids, comma-separated (ycb:011_banana,025_mug)."""
    out: Path = Path("objects")
    """Folder to write."""
    units: str = "auto"
    """Unit of the meshes' coordinates: m, cm, mm or in; auto: the unit the file declares (glTF: metres), else
    told from the size (0.02-0.5 units: metres; 20-500: millimetres), else refused."""
    scale: float | None = None
    """Factor applied after the unit (with --units auto and no declared unit, the mesh is taken as metres)."""
    density: float = 500.0
    """kg/m^3: the mass of a closed mesh is its volume times this."""
    mass: float | None = None
    """The mass in kg instead (needed for a mesh that is not closed: its inertia is then its convex hull's)."""
    name: str | None = None
    """The object's name, for one mesh (default: its file name)."""
    from_: Annotated[str | None, tyro.conf.arg(name="from")] = None
    """ycb: where the <id>_google_16k.tgz archives are: a URL folder, or a local folder (default: the YCB site)."""
    progress: bool = True
    """Show download progress (ycb:)."""
    json: bool = False
    """Print the result as one JSON object on stdout."""


@dataclass(frozen=True)
class ListConfig(Validated):
    """What an object set holds: name, mass and size (length x width x height as it lies in the bin)."""

    objects: Positional[str] = "builtin"
    """builtin or a directory laid out as <name>/model.urdf."""
    json: bool = False
    """Print the list as one JSON object on stdout."""


@dataclass(frozen=True)
class ShowConfig(Validated):
    """Drop one object in the bin and write its depth image as a PNG."""

    name: Positional[str]
    """The object's name in the set."""
    objects: str = "builtin"
    """builtin or a directory laid out as <name>/model.urdf."""
    png: Path = Path("object.png")
    """PNG to write."""
    seed: int = 0
    """Seed of the drop."""
    json: bool = False
    """Print the result as one JSON object on stdout."""
    sim: SimConfig = field(default_factory=SimConfig)
    """Simulator parameters."""


def run_import(cfg: ImportConfig) -> tuple[dict, str]:
    from hybridgrasp.errors import UserError
    from hybridgrasp.sim.mesh_import import import_meshes
    from hybridgrasp.sim.ycb import prepare

    ycb = [s for s in cfg.sources if s.startswith("ycb:")]
    meshes = [s for s in cfg.sources if not s.startswith("ycb:")]
    if len(ycb) > 1 or (ycb and meshes):
        raise UserError("give either one ycb:SET or mesh files and folders, not both (run objects import twice)")
    if ycb:
        done = prepare(cfg.out, ycb[0].removeprefix("ycb:") or "paper", cfg.from_, cfg.progress)
        text = "\n".join(f"{d['name']:<14} {d['id']:<20} {d['status']}" for d in done)
        return {"out": str(cfg.out), "objects": done}, text
    rows = import_meshes(list(meshes), cfg.out, units=cfg.units, scale=cfg.scale, density=cfg.density,
                         mass=cfg.mass, name=cfg.name)
    text = "\n".join(f"{r['name']:<14} {r['mass']:7.3f} kg  {' x '.join(f'{100 * x:.1f}' for x in r['size'])} cm  "
                     f"({r['units']}, scale {r['scale']:g}; mass {r['mass_source']})" for r in rows)
    return {"out": str(cfg.out), "objects": rows}, text + f"\nwrote {len(rows)} object(s) to {cfg.out}"


def object_rows(objects: str) -> list[dict]:
    """Name, mass (kg), size (length, width and height in metres as the object lies on its most stable face)
    and URDF of every object in a set."""
    from hybridgrasp.sim._bullet import connect
    from hybridgrasp.sim.extent import object_size
    from hybridgrasp.sim.objects import load_object_set

    object_set = load_object_set(objects)
    client = connect()
    rows = []
    try:
        for spec in object_set.objects:
            body = client.loadURDF(str(spec.urdf))
            rows.append({"name": spec.name, "mass": client.getDynamicsInfo(body, -1)[0],
                         "size": [round(x, 4) for x in object_size(spec.urdf).as_list()], "urdf": str(spec.urdf)})
            client.removeBody(body)
    finally:
        client.disconnect()
    return rows


def run_list(cfg: ListConfig) -> tuple[dict, str]:
    rows = object_rows(cfg.objects)
    text = "\n".join(f"{r['name']:<14} {r['mass']:7.3f} kg  {' x '.join(f'{100 * s:.1f}' for s in r['size'])} cm"
                     for r in rows)
    text += "\n(size: length x width x height, lying on its most stable face)"
    return {"objects": rows}, text


def run_show(cfg: ShowConfig) -> tuple[dict, str]:
    import numpy as np

    from hybridgrasp.sim.objects import load_object_set
    from hybridgrasp.sim.world import BinWorld
    object_set = load_object_set(cfg.objects)
    object_set.by_name(cfg.name)
    world = BinWorld(cfg.sim, object_set)
    try:
        world.reset(np.random.default_rng(cfg.seed), (cfg.name,))
        frame = world.render()
    finally:
        world.close()
    depth_png(frame.depth, cfg.png, f"{cfg.name} ({object_set.source})")
    return {"png": str(cfg.png), "name": cfg.name}, f"wrote {cfg.png}"


def depth_png(depth, path: Path, title: str) -> Path:
    """One depth image as a PNG with a colour bar in metres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.4, 4))
    im = ax.imshow(depth, cmap="viridis_r")
    fig.colorbar(im, ax=ax, label="depth (m)")
    ax.set(title=title, xticks=[], yticks=[])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
