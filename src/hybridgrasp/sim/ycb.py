"""``hybridgrasp objects import ycb:SET``: the paper's YCB objects (Calli et al. 2015, CC BY 4.0) from the
official 16k laser scans: download (resumable, checked), extract, V-HACD collision mesh, URDF."""

from __future__ import annotations

import os
import tarfile
import tempfile
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.errors import UserError

YCB_DATA = "http://ycb-benchmarks.s3-website-us-east-1.amazonaws.com/data/google/"
# The paper's eight (section 5.1), with their published masses in kg (YCB object set table).
PAPER_SET: dict[str, tuple[str, float]] = {
    "011_banana": ("banana", 0.066),
    "012_strawberry": ("strawberry", 0.018),
    "016_pear": ("pear", 0.049),
    "035_power_drill": ("power_drill", 0.895),
    "037_scissors": ("scissors", 0.082),
    "048_hammer": ("hammer", 0.665),
    "050_medium_clamp": ("clamp", 0.059),
    "056_tennis_ball": ("tennis_ball", 0.058),
}
DENSITY = 500.0  # kg/m^3: for an object without a published mass here, mass = DENSITY x hull volume
FRICTION = 0.7


@dataclass(frozen=True)
class YcbObject:
    """One object to prepare: its YCB id, the folder name it gets, and its mass (None: estimate)."""

    ycb_id: str
    name: str
    mass: float | None


def resolve_set(selection: str, source: str | None = None) -> list[YcbObject]:
    """``paper`` (the eight of the paper), ``all`` (every id in the site's ``objects.json``, next to the
    archives' folder) or a comma-separated list of YCB ids such as ``011_banana,025_mug``."""
    if selection == "paper":
        return [YcbObject(i, n, m) for i, (n, m) in PAPER_SET.items()]
    if selection == "all":
        return resolve_set(",".join(_all_ids(source)))
    out = []
    for ycb_id in (s.strip() for s in selection.split(",")):
        if not ycb_id:
            continue
        if len(ycb_id) < 5 or not ycb_id[:3].isdigit() or ycb_id[3] != "_":
            raise UserError(f"{ycb_id!r} is not a YCB object id (like 011_banana)")
        name, mass = PAPER_SET.get(ycb_id, (ycb_id[4:], None))
        out.append(YcbObject(ycb_id, name, mass))
    if not out:
        raise UserError(f"--set {selection!r} names no objects")
    return out


def _all_ids(source: str | None) -> list[str]:
    import json

    base = (source or YCB_DATA).rstrip("/")
    try:
        if base.startswith(("http://", "https://")):
            with urllib.request.urlopen(base.rsplit("/", 1)[0] + "/objects.json", timeout=60) as response:
                listing = json.loads(response.read())
        else:
            listing = json.loads((Path(base) / "objects.json").read_text())
        return list(listing["objects"])
    except (OSError, urllib.error.URLError, ValueError, KeyError) as exc:
        raise UserError(f"cannot read the YCB object list (objects.json) for --set all: {exc}") from None


def archive_name(ycb_id: str) -> str:
    return f"{ycb_id}_google_16k.tgz"


def download(url: str, dest: Path, progress: bool = True, attempts: int = 3) -> Path:
    """Fetch ``url`` to ``dest``, resuming a partial ``dest.part`` with an HTTP Range request."""
    from tqdm import tqdm

    part = dest.with_name(dest.name + ".part")
    for attempt in range(attempts):
        have = part.stat().st_size if part.exists() else 0
        request = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
        try:
            with urllib.request.urlopen(request, timeout=60) as response:
                if have and response.status != 206:  # the server ignored the range: start over
                    have = 0
                total = have + int(response.headers.get("Content-Length", 0) or 0)
                with open(part, "ab" if have else "wb") as f, tqdm(
                        total=total or None, initial=have, unit="B", unit_scale=True, desc=dest.name,
                        disable=not progress, leave=False) as bar:
                    while chunk := response.read(1 << 16):
                        f.write(chunk)
                        bar.update(len(chunk))
                if total and part.stat().st_size < total:
                    raise ConnectionError("connection closed early")
            os.replace(part, dest)
            return dest
        except urllib.error.HTTPError as exc:
            if exc.code == 416 and have:  # already complete
                os.replace(part, dest)
                return dest
            if exc.code == 404:
                raise UserError(f"no such object archive: {url} (404)") from None
            raise UserError(f"download of {url} failed: HTTP {exc.code}") from None
        except (urllib.error.URLError, ConnectionError, TimeoutError, OSError) as exc:
            if attempt + 1 == attempts:
                raise UserError(f"download of {url} failed after {attempts} attempts ({exc}); "
                                f"rerun to resume from {part.stat().st_size if part.exists() else 0} bytes") from None
    raise AssertionError("unreachable")


def extract_mesh(archive: Path, ycb_id: str, into: Path) -> Path:
    """Check the archive and extract ``<id>/google_16k/textured.*`` into ``into``; the .obj path."""
    wanted = f"{ycb_id}/google_16k/textured.obj"
    try:
        with tarfile.open(archive, "r:gz") as tar:
            names = tar.getnames()
            if wanted not in names:
                raise UserError(f"archive {archive} has no {wanted}: not a YCB google_16k archive")
            for member in tar.getmembers():
                base = os.path.basename(member.name)
                if member.isfile() and member.name.startswith(f"{ycb_id}/google_16k/") and base.startswith(
                        ("textured.", "texture_map")):
                    source = tar.extractfile(member)
                    (into / base).write_bytes(source.read())
    except (tarfile.TarError, EOFError, OSError) as exc:
        raise UserError(f"archive {archive} is corrupt ({exc}); delete it and rerun") from None
    return into / "textured.obj"


def object_urdf(name: str, comment: str, mass: float, com, inertia, visual: str) -> str:
    """One rigid object's URDF: its visual mesh, ``collision_vhacd.obj`` beside it, the YCB objects' contact
    friction, ``mass`` (kg) at ``com`` with the 3 x 3 ``inertia`` about it (kg m^2), and ``comment`` saying where
    it came from."""
    x, y, z = com
    i = np.asarray(inertia, dtype=np.float64)
    return f"""<?xml version="1.0"?>
<!-- {comment} -->
<robot name="{name}">
  <link name="baseLink">
    <contact>
      <lateral_friction value="{FRICTION}"/>
      <rolling_friction value="0.001"/>
      <spinning_friction value="0.001"/>
    </contact>
    <inertial>
      <origin rpy="0 0 0" xyz="{x:.5f} {y:.5f} {z:.5f}"/>
      <mass value="{mass:.4f}"/>
      <inertia ixx="{i[0, 0]:.4e}" ixy="{i[0, 1]:.4e}" ixz="{i[0, 2]:.4e}"
               iyy="{i[1, 1]:.4e}" iyz="{i[1, 2]:.4e}" izz="{i[2, 2]:.4e}"/>
    </inertial>
    <visual>
      <geometry><mesh filename="{visual}" scale="1 1 1"/></geometry>
    </visual>
    <collision>
      <geometry><mesh filename="collision_vhacd.obj" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>
"""


def _mesh_box(obj: Path) -> tuple[list[float], list[float]]:
    """Axis-aligned bounds of an OBJ's vertices."""
    lo, hi = [float("inf")] * 3, [float("-inf")] * 3
    with open(obj) as f:
        for line in f:
            if line.startswith("v "):
                p = [float(c) for c in line.split()[1:4]]
                lo = [min(a, b) for a, b in zip(lo, p, strict=True)]
                hi = [max(a, b) for a, b in zip(hi, p, strict=True)]
    if lo[0] == float("inf"):
        raise UserError(f"mesh {obj} has no vertices")
    return lo, hi


def build_object(obj: YcbObject, archive: Path, out: Path) -> Path:
    """Write ``out/<name>/`` (mesh, V-HACD hulls, model.urdf) via a temporary folder renamed at the end."""
    from hybridgrasp.sim._bullet import pb, quiet_stdout

    final = out / obj.name
    if final.exists():
        raise UserError(f"{final} exists but holds no model.urdf: move it away and rerun")
    with tempfile.TemporaryDirectory(dir=out, prefix=f".{obj.name}.") as tmp:
        work = Path(tmp)
        mesh = extract_mesh(archive, obj.ycb_id, work)
        hulls = work / "collision_vhacd.obj"
        with quiet_stdout():
            pb.vhacd(str(mesh), str(hulls), str(work / "vhacd.log"))
        (work / "vhacd.log").unlink(missing_ok=True)
        if not hulls.is_file() or hulls.stat().st_size == 0:
            raise UserError(f"V-HACD made no collision mesh for {obj.ycb_id}")
        lo, hi = _mesh_box(hulls)
        size = [h - low for low, h in zip(lo, hi, strict=True)]
        mass = obj.mass if obj.mass is not None else DENSITY * size[0] * size[1] * size[2] * 0.5
        inertia = (mass * (size[1] ** 2 + size[2] ** 2) / 12, mass * (size[0] ** 2 + size[2] ** 2) / 12,
                   mass * (size[0] ** 2 + size[1] ** 2) / 12)
        com = tuple((low + h) / 2 for low, h in zip(lo, hi, strict=True))
        source = "published (YCB)" if obj.mass is not None else f"estimated, {DENSITY:.0f} kg/m^3 x half the hull box"
        comment = (f'YCB object "{obj.name}" (Calli et al. 2015, CC BY 4.0), made by hybridgrasp objects import.\n'
                   f"     Mass: {source}.")
        (work / "model.urdf").write_text(object_urdf(obj.name, comment, mass, com, np.diag(inertia), "textured.obj"))
        os.replace(work, final)
        work.mkdir()  # the context manager removes what it made
    return final


def prepare(out: Path, selection: str, source: str | None, progress: bool = True) -> list[dict]:
    """Prepare every selected object into ``out``; objects already there are skipped."""
    out.mkdir(parents=True, exist_ok=True)
    cache = out / ".archives"
    cache.mkdir(exist_ok=True)
    done = []
    for obj in resolve_set(selection, source):
        if (out / obj.name / "model.urdf").is_file():
            done.append({"id": obj.ycb_id, "name": obj.name, "status": "exists"})
            continue
        name = archive_name(obj.ycb_id)
        if source is not None and not source.startswith(("http://", "https://")):
            archive = Path(source) / name
            if not archive.is_file():
                raise UserError(f"{archive} does not exist (expected the official {name} in --from)")
        else:
            archive = cache / name
            if not archive.is_file():
                download((source or YCB_DATA).rstrip("/") + "/" + name, archive, progress)
        try:
            build_object(obj, archive, out)
        except UserError:
            if archive.parent == cache:  # a corrupt download: fetch it again next time
                archive.unlink(missing_ok=True)
            raise
        done.append({"id": obj.ycb_id, "name": obj.name, "status": "prepared"})
    return done
