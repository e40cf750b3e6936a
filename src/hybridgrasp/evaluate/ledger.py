"""The final-seed ledger: every evaluation on the final seeds, once per configuration, appended to a committed file.

A configuration is a method (its planner), its checkpoint's digest (the SHA-256 of its weights file) and the
protocol (objects, layout, rounds or grasps per seed, seeds, the rules). ``evaluate --final`` refuses a
configuration the ledger already holds, unless ``--reproduces``: then it must give that entry's numbers again.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import shlex
import sys
from pathlib import Path

from hybridgrasp.errors import UserError

LEDGER = Path("docs/ledger.jsonl")
"""The ledger, one JSON object a line, relative to where ``evaluate --final`` runs (the repository's root)."""


def weights_digest(checkpoint: Path | None) -> str | None:
    """SHA-256 of a run directory's ``model.safetensors`` (None without a checkpoint)."""
    if checkpoint is None:
        return None
    path = Path(checkpoint) / "model.safetensors"
    if not path.is_file():
        raise UserError(f"checkpoint {checkpoint} has no weights (model.safetensors) to record in the ledger")
    return hashlib.sha256(path.read_bytes()).hexdigest()


def protocol(cfg, n: int) -> dict:
    """What an evaluation column measured, as the ledger keys it."""
    scene = cfg.sim.scene
    return {"objects": cfg.objects, "layout": scene.layout, "num_objects": scene.num_objects, "per_seed": n,
            "seeds": cfg.seed_values(n), "avoid_retries": cfg.avoid_retries, "sample": cfg.sample,
            "robot": cfg.sim.robot}


def read_ledger(path: Path) -> list[dict]:
    if not Path(path).is_file():
        return []
    entries = []
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.strip():
            try:
                entries.append(json.loads(line))
            except json.JSONDecodeError:
                raise UserError(f"ledger {path} line {number} is not JSON") from None
    return entries


def _key(entry: dict) -> tuple:
    return entry["policy"], entry["digest"], json.dumps(entry["protocol"], sort_keys=True)


def planned_entries(cfg, methods) -> list[dict]:
    """The ledger's keys of the configurations an evaluation will measure (results still to come)."""
    return [{"method": m.label, "policy": m.policy, "checkpoint": str(m.checkpoint) if m.checkpoint else None,
             "digest": weights_digest(m.checkpoint), "protocol": protocol(cfg, n), "n": n}
            for m in methods for n in cfg.trials]


def check_new(entries: list[dict], ledger: Path, reproduces: bool) -> None:
    """Refuse a configuration already in the ledger (unless ``reproduces``), and with ``reproduces`` one that is
    not, before anything is evaluated."""
    held = {_key(e) for e in read_ledger(ledger)}
    for e in entries:
        if _key(e) in held and not reproduces:
            raise UserError(f"{e['method']} with these weights and this protocol is already in {ledger}: a "
                            "configuration is evaluated on the final seeds once (--reproduces checks an entry again)")
        if _key(e) not in held and reproduces:
            raise UserError(f"--reproduces: {ledger} holds no entry for {e['method']} with these weights and this "
                            "protocol")


def _figures(cell: dict) -> dict:
    if "clutter" in cell:
        c = cell["clutter"]
        return {k: {"mean": c[k]["mean"], "std": c[k]["std"], "per_seed": c[k]["per_seed"]} for k in ("gsr", "dr")}
    return {"success": {"mean": cell["mean"], "std": cell["std"], "per_seed": cell["per_seed"]}}


def record(entries: list[dict], cells: dict, out: Path, ledger: Path, reproduces: bool) -> list[dict]:
    """Append each measured configuration to the ledger; with ``reproduces``, compare it with its entry instead
    (a difference is an error naming the method)."""
    held = {_key(e): e for e in read_ledger(ledger)}
    written = []
    for e in entries:
        cell = cells[(e["method"], e["n"])]
        row = {**{k: v for k, v in e.items() if k != "n"}, "recipe": _recipe(e["checkpoint"]),
               "date": datetime.date.today().isoformat(), "outcomes": str(Path(out) / "outcomes"
                                                                          / f"{e['method']}-n{e['n']}.json"),
               "command": "hybridgrasp " + shlex.join(sys.argv[1:]), "results": _figures(cell)}
        if reproduces:
            if held[_key(e)]["results"] != row["results"]:
                raise UserError(f"{e['method']} did not reproduce its ledger entry ({held[_key(e)]['date']}): "
                                f"{row['results']} against {held[_key(e)]['results']}")
            continue
        written.append(row)
    if written:
        Path(ledger).parent.mkdir(parents=True, exist_ok=True)
        with open(ledger, "a") as f:
            for row in written:
                f.write(json.dumps(row, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
    return written


def _recipe(checkpoint: str | None) -> str | None:
    if checkpoint is None:
        return None
    config = Path(checkpoint) / "train_config.json"
    if not config.is_file():
        return None
    try:
        return json.loads(config.read_text()).get("recipe")
    except json.JSONDecodeError:
        return None
