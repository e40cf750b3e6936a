"""Checkpoints as a run directory: ``model.safetensors`` + ``config.json`` (never pickles)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from hybridgrasp.errors import UserError

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def save_weights(run: Path, state: dict, config: dict | None, name: str = WEIGHTS) -> None:
    """Write tensors and their JSON config atomically (a kill mid-write leaves the previous pair); ``config``
    None: the tensors only (a second set of weights beside a run's own, whose config.json it leaves alone)."""
    run.mkdir(parents=True, exist_ok=True)
    tmp = run / f".{name}.tmp"
    tmp.write_bytes(tensor_bytes(state))
    os.replace(tmp, run / name)
    if config is not None:
        save_config(run, config)


def tensor_bytes(tensors: dict) -> bytes:
    """Tensors as the bytes of a safetensors file (detached, contiguous, on the CPU)."""
    from safetensors.torch import save

    return save({k: v.detach().contiguous().cpu() for k, v in tensors.items()})


def config_text(config: dict) -> str:
    """A run directory's config.json as written."""
    return json.dumps(config, indent=2, sort_keys=True) + "\n"


def save_config(run: Path, config: dict) -> None:
    """Write a run directory's JSON config atomically."""
    cfg_tmp = run / f".{CONFIG}.tmp"
    cfg_tmp.write_text(config_text(config))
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


RUN_FILES = (WEIGHTS, CONFIG, "train_config.json", "objects.json")
"""What a checkpoint folder read by URL is made of: the weights and their config are needed, the run's settings
and objects (what ``evaluate`` checks seeds and held-out objects against) are taken where they are."""


def cache_dir() -> Path:
    """Where checkpoints read by URL are kept: ``$HYBRIDGRASP_CACHE`` or ``~/.cache/hybridgrasp``, then
    ``checkpoints/``."""
    root = os.environ.get("HYBRIDGRASP_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "hybridgrasp")
    return Path(root) / "checkpoints"


def resolve_checkpoint(location: str) -> Path:
    """A local run directory for ``location``: a path as it is, or a URL (``https://…/run``, ``s3://…``, any
    fsspec URL) fetched into the cache, optionally pinned by ``#sha256=HEX``: the SHA-256 of its weights, which
    the ledger records. A cached copy is used without the network; a pinned one is checked every time, and a
    digest that does not match is refused (the cache keeps nothing unchecked)."""
    import hashlib

    from hybridgrasp import storage

    url, _, fragment = location.partition("#")
    pin = fragment.removeprefix("sha256=").lower() if fragment else None
    if fragment and (not fragment.startswith("sha256=") or len(pin) != 64):
        raise UserError(f"checkpoint {location}: the part after # must be sha256=<64 hex digits>")
    if not storage.is_url(url):
        path = Path(url)
        if pin is not None:
            _check_digest(path / WEIGHTS, pin, location)
        return path
    folder = cache_dir() / hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:32]
    if not (folder / WEIGHTS).is_file():
        _fetch(url.rstrip("/"), folder)
    if pin is not None:
        _check_digest(folder / WEIGHTS, pin, location)
    return folder


def _fetch(url: str, folder: Path) -> None:
    """The run's files from ``url`` into ``folder``, written beside it first: a failed fetch leaves nothing."""
    import shutil
    import tempfile

    from hybridgrasp import storage

    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".fetch-", dir=folder.parent))
    try:
        for name in RUN_FILES:
            try:
                with storage.open_binary(f"{url}/{name}") as src, open(tmp / name, "wb") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
            except UserError:
                if name in (WEIGHTS, CONFIG):
                    raise
                (tmp / name).unlink(missing_ok=True)
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_digest(weights: Path, pin: str, location: str) -> None:
    import hashlib

    if not weights.is_file():
        raise UserError(f"checkpoint {location} has no weights ({WEIGHTS})")
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    if digest != pin:
        raise UserError(f"checkpoint {location}: its weights' SHA-256 is {digest}, not the pinned {pin}")
