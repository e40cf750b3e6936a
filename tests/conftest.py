"""Shared fixtures: the paper's YCB objects when ../shared/ycb is there, else the built-in set."""

from __future__ import annotations

from pathlib import Path

import pytest

from hybridgrasp.sim import SceneConfig, SimConfig

ROOT = Path(__file__).resolve().parents[1]
YCB = ROOT.parent / "shared" / "ycb"


def object_sets() -> list[str]:
    """Every object set the tests can reach: built-in always, the YCB folder where it exists."""
    return ["builtin"] + ([str(YCB)] if (YCB / "banana" / "model.urdf").is_file() else [])


@pytest.fixture(params=object_sets(), ids=lambda s: "builtin" if s == "builtin" else "ycb")
def objects(request) -> str:
    return request.param


@pytest.fixture
def small_config() -> SimConfig:
    return SimConfig(scene=SceneConfig(image_size=64))
