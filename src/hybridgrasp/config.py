"""Validated frozen configs: every stage config checks itself, naming the field that is wrong.

The CLI builds configs with validation deferred, then validates the whole tree itself, so that a bad value
becomes one line on stderr rather than the argument parser's error box.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import math
from pathlib import Path
from typing import Annotated, Any, TypeVar

from tyro.conf import Suppress

T = TypeVar("T")
Hidden = Annotated[T, Suppress]
"""A setting only recipes change (``--recipe NAME`` or ``--recipe FILE.json``): in the config, its JSON and the
run's checks, but not a command-line option (``--print-config`` shows it)."""

_DEFERRED = contextvars.ContextVar("hybridgrasp_deferred_validation", default=False)


class Validated:
    """Mixin for frozen dataclasses: ``validate()`` runs on construction unless deferred."""

    def __post_init__(self) -> None:
        if not _DEFERRED.get():
            self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""


@contextlib.contextmanager
def deferred_validation():
    token = _DEFERRED.set(True)
    try:
        yield
    finally:
        _DEFERRED.reset(token)


def validate_tree(config: Any) -> None:
    """Validate a config and every config nested in it, innermost first."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        for f in dataclasses.fields(config):
            validate_tree(getattr(config, f.name))
        if isinstance(config, Validated):
            config.validate()


def require_positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def require_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def require_int(name: str, value: Any, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or high is not None and value > high:
        bound = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be an integer {bound}, got {value!r}")


def to_jsonable(value: Any) -> Any:
    """A config (or any nest of dataclasses, paths, tuples) as plain JSON types."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if hasattr(value, "value") and hasattr(type(value), "__members__"):
        return value.value
    return value


def write_config(config: Any, path: Path) -> None:
    """Write the resolved config as JSON (next to every output)."""
    path.write_text(json.dumps(to_jsonable(config), indent=2) + "\n")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ThreadOptions:
    """The training process's thread count (a mixin of training configs; keyword-only, so it goes beside their
    required fields)."""

    threads: int | None = None
    """Intra-op threads of training (default: torch's, one per core or $OMP_NUM_THREADS). Weights are bit for
    bit the same for the same seed, settings and thread count on the same kind of CPU; another count sums in
    another order and trains other weights. The count used is recorded with each checkpoint."""

    def validate_threads(self) -> None:
        if self.threads is not None:
            require_int("threads", self.threads, 1)


@dataclasses.dataclass(frozen=True)
class RunOptions(ThreadOptions):
    """What every resumable training run takes beside its settings (a mixin of their configs); none of them
    changes what the run computes (the thread count only how its sums round), so a resumed run may give them
    anew."""

    resume: bool = False
    """Continue from the last checkpoint of --out."""
    stop_after: int | None = None
    """Stop after this many iterations (checkpointed) as if interrupted; --resume continues the run."""
    rerun: bool = False
    """Also stream the curves and sample maps (the position probability or Q map, and the angle map) to
    <out>/training.rrd (open it with `rerun`)."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the final figures as one JSON object on stdout."""
    print_config: bool = False
    """Print every resolved setting (the recipe's included) as JSON, and stop."""

    def validate_run_options(self) -> None:
        if self.stop_after is not None:
            require_int("stop_after", self.stop_after, 1)
        self.validate_threads()


RUN_OPTIONS = tuple(f.name for f in dataclasses.fields(RunOptions))
"""None of them changes what a run computes: a resumed run may give them anew."""
