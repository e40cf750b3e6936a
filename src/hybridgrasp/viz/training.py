"""Training runs streamed to Rerun (``--rerun``): curves as scalars and sample probability maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hybridgrasp.viz.figures import angle_colors, colormap, depth_range


class TrainingStream:
    """A Rerun recording saved to ``path`` (``rerun path`` opens it, also while training runs)."""

    def __init__(self, name: str, path: Path, timeline: str) -> None:
        import rerun as rr

        self.rr = rr
        self.timeline = timeline
        self.rec = rr.RecordingStream(f"hybridgrasp-train-{name}")
        self.rec.save(str(path))

    def scalars(self, step: int, values: dict) -> None:
        self.rec.set_time(self.timeline, sequence=step)
        for key, value in values.items():
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value == value:
                self.rec.log(f"/train/{key}", self.rr.Scalars(float(value)))

    def maps(self, step: int, depth: np.ndarray, probability: np.ndarray, angle: np.ndarray) -> None:
        rr = self.rr
        self.rec.set_time(self.timeline, sequence=step)
        self.rec.log("/sample/depth", rr.DepthImage(depth, meter=1.0, colormap="viridis",
                                                    depth_range=depth_range(depth)))
        self.rec.log("/sample/position_probability", rr.Image(colormap(probability, "inferno")))
        self.rec.log("/sample/angle", rr.Image(angle_colors(angle)))

    def close(self) -> None:
        self.rec.flush()
