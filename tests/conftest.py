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


@pytest.fixture(scope="session")
def untrained_hpg(tmp_path_factory) -> Path:
    """An untrained H-PG actor's run directory: contracts about rollouts do not depend on training."""
    import torch

    from hybridgrasp.policies import hpg
    from hybridgrasp.policies.checkpoint import save_weights

    torch.manual_seed(0)
    run = tmp_path_factory.mktemp("ckpt") / "hpg"
    save_weights(run, hpg.HybridActor().state_dict(), {"architecture": hpg.ARCHITECTURE, "sigma": 0.2})
    return run
