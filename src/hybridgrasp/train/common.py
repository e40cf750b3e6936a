"""What every training run shares: optimizer state as safetensors, metrics as JSON lines, loss figures."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import torch

from hybridgrasp.config import to_jsonable
from hybridgrasp.errors import UserError

OPTIMIZER = "optimizer.safetensors"
STATE = "state.json"
METRICS = "metrics.jsonl"


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer's state dict into tensors (safetensors) and plain JSON (no pickle anywhere)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, slots in state["state"].items():
        for key, value in slots.items():
            if torch.is_tensor(value):
                tensors[f"{pid}.{key}"] = value
            else:
                scalars[f"{pid}.{key}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    slots: dict[int, dict] = {}
    for name, value in {**tensors, **meta["scalars"]}.items():
        pid, key = name.split(".", 1)
        slots.setdefault(int(pid), {})[key] = value
    optimizer.load_state_dict({"state": slots, "param_groups": meta["param_groups"]})


def save_training_state(run: Path, optimizer: torch.optim.Optimizer, state: dict) -> None:
    """Optimizer tensors and the JSON training state (iteration/epoch, RNG states, ...), each atomically."""
    from safetensors.torch import save_file

    tensors, meta = optimizer_tensors(optimizer)
    tmp = run / f".{OPTIMIZER}.tmp"
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, run / OPTIMIZER)
    tmp = run / f".{STATE}.tmp"
    tmp.write_text(json.dumps({**state, "optimizer": meta}, indent=1) + "\n")
    os.replace(tmp, run / STATE)


def load_training_state(run: Path, optimizer: torch.optim.Optimizer) -> dict:
    from safetensors.torch import load_file

    if not (run / STATE).is_file() or not (run / OPTIMIZER).is_file():
        raise UserError(f"cannot resume {run}: no {STATE} and {OPTIMIZER} (was it ever checkpointed?)")
    state = json.loads((run / STATE).read_text())
    restore_optimizer(optimizer, load_file(str(run / OPTIMIZER)), state.pop("optimizer"))
    return state


def append_metrics(run: Path, row: dict) -> None:
    with open(run / METRICS, "a") as f:
        f.write(json.dumps(row) + "\n")


def read_metrics(run: Path, upto: int | None = None, key: str = "epoch") -> list[dict]:
    """Metric rows of a run, optionally only those with ``key`` < ``upto`` (the checkpointed ones)."""
    path = run / METRICS
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if upto is None or r[key] < upto]


def rewrite_metrics(run: Path, rows: list[dict]) -> None:
    tmp = run / f".{METRICS}.tmp"
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, run / METRICS)


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _defaults(cfg) -> dict:
    fields = dataclasses.fields(cfg)
    return {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
            for f in fields if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}


def check_same_settings(cfg, saved: dict, may_change: tuple[str, ...], action: str) -> None:
    """Refuse to continue a run (resume, branch) with a setting that differs from the one it was started
    with, naming the first: any setting outside ``may_change`` feeds what the run computes, so another value
    would not continue the run but splice two. A setting the saved run predates counts as its default."""
    now, before, default = _flat(to_jsonable(cfg)), _flat(saved), _flat(to_jsonable(_defaults(cfg)))
    for key in sorted(now):
        if key.split(".")[0] not in may_change and now[key] != before.get(key, default.get(key)):
            raise UserError(f"cannot {action} with --{key.replace('_', '-')} {now[key]!r}: "
                            f"the run was started with {before.get(key, default.get(key))!r}")
