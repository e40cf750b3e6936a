"""Checkpoints as a run directory: ``model.safetensors`` + ``config.json`` (never pickles)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from hybridgrasp.errors import UserError

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def save_weights(run: Path, state: dict, config: dict, name: str = WEIGHTS) -> None:
    """Write tensors and their JSON config atomically (a kill mid-write leaves the previous pair)."""
    from safetensors.torch import save_file

    run.mkdir(parents=True, exist_ok=True)
    tmp = run / f".{name}.tmp"
    save_file({k: v.detach().contiguous().cpu() for k, v in state.items()}, str(tmp))
    os.replace(tmp, run / name)
    save_config(run, config)


def save_config(run: Path, config: dict) -> None:
    """Write a run directory's JSON config atomically."""
    cfg_tmp = run / f".{CONFIG}.tmp"
    cfg_tmp.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    os.replace(cfg_tmp, run / CONFIG)


def read_config(run: Path) -> dict:
    """The JSON config of a run directory; one-line errors for what is missing or malformed."""
    run = Path(run)
    if not run.is_dir():
        raise UserError(f"checkpoint {run} is not a run directory (expected {WEIGHTS} and {CONFIG} inside)")
    path = run / CONFIG
    if not path.is_file():
        raise UserError(f"checkpoint {run} has no {CONFIG}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"checkpoint config {path} is not valid JSON: {exc}") from None


def load_weights(run: Path, model, name: str = WEIGHTS) -> None:
    """Load ``run/name`` into ``model``; a missing file or another architecture is a one-line error."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(run) / name
    if not path.is_file():
        raise UserError(f"checkpoint {run} has no weights ({name})")
    try:
        state = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"weights {path} are not a readable safetensors file: {exc}") from None
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(expected[k].shape) != tuple(state[k].shape))
    if missing or unexpected or wrong:
        if missing or unexpected:
            detail = f"missing {missing[:3]}" if missing else f"unexpected {unexpected[:3]}"
        else:
            key = wrong[0]
            detail = f"shape of {key} is {tuple(state[key].shape)}, expected {tuple(expected[key].shape)}"
        raise UserError(f"weights {path} are of another architecture ({detail})")
    model.load_state_dict(state)
