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
from typing import Any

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
