"""Where episodes run: this machine's process pool (``--backend local``) or Ray actors (``--backend ray``).

Both are one object with the same seam: ``run(episodes, settings, seed)`` yields records in index order,
``publish(state, version)`` hands a learned planner new weights, ``close()`` ends the workers. The driver
alone writes the log, so a log holds the same payloads whichever backend and however many workers made it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from hybridgrasp.collect.rollout import EpisodeRunner, RolloutSpec
from hybridgrasp.config import require_choice

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class BackendOptions:
    """The two options every stage that runs episodes takes (a mixin of their configs)."""

    backend: str = "local"
    """Where episodes run: local (worker processes on this machine) or ray (Ray actors, one per worker, on
    this machine or a cluster; `pip install -e '.[ray]'`)."""
    ray_address: str | None = None
    """--backend ray: the cluster to join (auto: the one `ray start` runs here; HOST:PORT: its head); default:
    $RAY_ADDRESS where set, else a Ray of this command's own on this machine."""

    def validate_backend(self) -> None:
        require_choice("backend", self.backend, BACKENDS)
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError("ray_address is for --backend ray")


def make_runner(spec: RolloutSpec, workers: int, options: BackendOptions):
    """The episode runner the options name, its workers built and warmed up."""
    if options.backend == "ray":
        from hybridgrasp.collect.ray_backend import RayRunner

        return RayRunner(spec, workers, options.ray_address)
    return EpisodeRunner(spec, workers)


def backend_fields(options: BackendOptions) -> dict:
    """The backend options of one config, to hand on to another stage's config."""
    return {f.name: getattr(options, f.name) for f in dataclasses.fields(BackendOptions)}
