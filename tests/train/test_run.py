"""A run directory's checkpoint is one commit: a kill at any moment of writing it leaves the previous checkpoint
or the new one whole, never the weights of one beside the optimizer and state of the other."""

import dataclasses
import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from hybridgrasp.errors import UserError
from hybridgrasp.train.run import RunDir


@dataclasses.dataclass
class Settings:
    out: Path
    resume: bool = True
    threads: int | None = None


class Killed(Exception):
    """Where the process would have died."""


def _trained(steps: int):
    """A tiny model and optimizer after ``steps`` updates (deterministic), with a second network beside it."""
    torch.manual_seed(0)
    model, other = torch.nn.Linear(3, 2), torch.nn.Linear(2, 1)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1)
    for _ in range(steps):
        optimizer.zero_grad()
        model(torch.ones(4, 3)).square().sum().backward()
        optimizer.step()
        other.weight.data += 1.0
    return model, optimizer, other


def _checkpoint(out: Path, steps: int) -> None:
    model, optimizer, other = _trained(steps)
    RunDir(Settings(out), "test", "step", ()).checkpoint(model, optimizer, steps, {"arch": "linear"},
                                                        also={"other.safetensors": other.state_dict()})


def _resumed(out: Path):
    model, optimizer, _ = _trained(0)
    run = RunDir(Settings(out), "test", "step", ())
    return run.start(model, optimizer), model, optimizer


def _same(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("survived", range(6))  # the state's replace, then the four files' (0: before the state)
def test_a_checkpoint_killed_at_any_moment_resumes_one_whole_checkpoint(tmp_path, monkeypatch, survived):
    _checkpoint(tmp_path, 1)
    real, calls = os.replace, []

    def replace(src, dst):
        if len(calls) == survived:
            raise Killed
        calls.append(dst)
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    try:
        _checkpoint(tmp_path, 2)
    except Killed:
        pass
    monkeypatch.setattr(os, "replace", real)
    step, model, optimizer = _resumed(tmp_path)
    expected = 1 if survived == 0 else 2  # the state is the commit: once it is written, the checkpoint is the new one
    assert step == expected
    want_model, want_optimizer, want_other = _trained(expected)
    assert _same(model.state_dict(), want_model.state_dict())
    assert _same(load_file(str(tmp_path / "other.safetensors")), want_other.state_dict())
    got, want = optimizer.state_dict()["state"], want_optimizer.state_dict()["state"]
    assert all(torch.equal(got[p]["exp_avg"], want[p]["exp_avg"]) for p in want)
    assert json.loads((tmp_path / "config.json").read_text())["step"] == expected
    assert not list(tmp_path.glob(".*"))  # nothing staged is left behind


def test_a_file_replaced_after_its_checkpoint_refuses_to_resume(tmp_path):
    _checkpoint(tmp_path, 1)
    weights = (tmp_path / "model.safetensors").read_bytes()
    _checkpoint(tmp_path / "later", 2)
    (tmp_path / "model.safetensors").write_bytes((tmp_path / "later" / "model.safetensors").read_bytes())
    with pytest.raises(UserError, match=r"model.safetensors is not the file its state.json was checkpointed with"):
        _resumed(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(weights)
    assert _resumed(tmp_path)[0] == 1


def test_a_checkpoint_from_before_states_named_their_files_still_resumes(tmp_path):
    _checkpoint(tmp_path, 1)
    state = json.loads((tmp_path / "state.json").read_text())
    assert set(state.pop("files")) == {"model.safetensors", "config.json", "optimizer.safetensors",
                                      "other.safetensors"}
    (tmp_path / "state.json").write_text(json.dumps(state))
    step, model, _ = _resumed(tmp_path)
    assert step == 1 and _same(model.state_dict(), _trained(1)[0].state_dict())
