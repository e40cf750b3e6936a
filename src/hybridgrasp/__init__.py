"""hybridgrasp: learn where (a pixel) and how (a rotation) to grasp from one depth image.

What a user scripts with, importable from here (each loaded on first use, so ``import hybridgrasp`` costs
nothing): the environment, the planners, rollouts and the log, the datasets, evaluation. docs/api.md.
"""

from __future__ import annotations

import importlib

from hybridgrasp._version import __version__

_EXPORTS = {
    "GraspEnv": "hybridgrasp.sim.env", "SimConfig": "hybridgrasp.sim.config", "SceneConfig": "hybridgrasp.sim.config",
    "Grasp": "hybridgrasp.sim.grasp", "Tried": "hybridgrasp.sim.grasp", "load_object_set": "hybridgrasp.sim.objects",
    "Episode": "hybridgrasp.logs.records", "Step": "hybridgrasp.logs.records", "LogWriter": "hybridgrasp.logs.writer",
    "read_episodes": "hybridgrasp.logs.reader",
    "GraspPlan": "hybridgrasp.policies.base", "Planner": "hybridgrasp.policies.base",
    "PlannerContext": "hybridgrasp.policies.base", "PlannerSettings": "hybridgrasp.policies.base",
    "make_planner": "hybridgrasp.policies.base", "planner_names": "hybridgrasp.policies.base",
    "register": "hybridgrasp.policies.base", "Probing": "hybridgrasp.policies.base",
    "RolloutSpec": "hybridgrasp.collect.rollout", "run_episodes": "hybridgrasp.collect.rollout",
    "CollectConfig": "hybridgrasp.collect.stage", "collect_episodes": "hybridgrasp.collect.stage",
    "GGCNNDatasetConfig": "hybridgrasp.datasets.ggcnn", "build_ggcnn_dataset": "hybridgrasp.datasets.ggcnn",
    "read_ggcnn_split": "hybridgrasp.datasets.ggcnn",
    "PGDatasetConfig": "hybridgrasp.datasets.pg", "build_pg_dataset": "hybridgrasp.datasets.pg",
    "read_pg_rows": "hybridgrasp.datasets.pg",
    "EvaluateConfig": "hybridgrasp.evaluate.stage", "evaluate_methods": "hybridgrasp.evaluate.stage",
    "GraspPlanner": "hybridgrasp.evaluate.plan", "plan_grasp": "hybridgrasp.evaluate.plan",
    "read_depth": "hybridgrasp.evaluate.plan", "CameraModel": "hybridgrasp.sim.views",
    "load_camera": "hybridgrasp.sim.views",
}
"""Name -> defining module. ``collect`` and ``evaluate`` are exported as ``collect_episodes`` and
``evaluate_methods``: a package attribute cannot share its name with a subpackage (importing
``hybridgrasp.collect.…`` anywhere would replace it with the module)."""

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'hybridgrasp' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
