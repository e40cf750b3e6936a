"""Planners from other installed packages (the ``hybridgrasp.planners`` entry points): the planner that
docs/extending.md shows, installed as a distribution of its own, runs by name in ``collect``."""

import re
import sys
from pathlib import Path

import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.logs.reader import read_episodes
from hybridgrasp.policies.base import PlannerContext, make_planner, planner_names

DOC = Path(__file__).parents[2] / "docs" / "extending.md"


def _install(root: Path, entry: str, module: str) -> None:
    """A distribution ``my-planners`` on ``root`` (a path on sys.path) declaring ``entry``."""
    (root / "my_planners").mkdir()
    (root / "my_planners" / "__init__.py").write_text("")
    (root / "my_planners" / "tallest.py").write_text(module)
    info = root / "my_planners-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-planners\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[hybridgrasp.planners]\n{entry}\n")


@pytest.fixture
def installed(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    _install(tmp_path, "tallest = my_planners.tallest:factory\nbroken = my_planners.missing:factory", blocks[0])
    monkeypatch.syspath_prepend(str(tmp_path))
    yield blocks[1]
    for name in [m for m in sys.modules if m.startswith("my_planners")]:
        del sys.modules[name]


def test_the_documented_planner_runs_in_collect_by_its_entry_point_name(installed, tmp_path):
    assert "tallest" in planner_names()
    out = tmp_path / "tallest.mcap"
    assert main(["collect", "--policy", "tallest", "--episodes", "3", "--out", str(out), "--no-progress",
                 "--sim.scene.image-size", "48"]) == 0
    episodes = list(read_episodes(out, images=True))
    assert [e.planner for e in episodes] == ["tallest"] * 3
    for e in episodes:
        step = e.steps[0]
        height = 0.625 - step.depth
        assert height[step.grasp.v, step.grasp.u] == pytest.approx(height.max())


def test_the_documented_test_passes(installed):
    namespace: dict = {}
    exec(compile(installed, str(DOC), "exec"), namespace)
    namespace["test_tallest_grasps_the_highest_point"]()


def test_a_broken_plugin_is_one_line_naming_it(installed, tmp_path):
    from hybridgrasp.sim import GraspEnv

    env = GraspEnv("builtin")
    with pytest.raises(UserError, match="'broken'.*failed to load"):
        make_planner("broken", PlannerContext(env.camera, env.config.gripper))
    env.close()
