"""The equivariant learner's replay buffer of its own grasps, saved in chunks, and the symmetric augmentation of
a stored grasp (a turn of the image about its centre, and a mirror)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hybridgrasp.errors import UserError

CHUNKS = "buffer"
"""The run directory's folder of buffer chunks, ``grasps-<first>.safetensors``: each written once, at a
checkpoint, with the grasps since the last."""


@dataclass(frozen=True)
class Transition:
    """One grasp the learner made: the image it saw, where and how it grasped, and the reward."""

    depth: np.ndarray
    u: int
    v: int
    angle: float
    reward: float


def augment(t: Transition, theta: float, mirror: bool) -> Transition | None:
    """``t`` with its image turned by ``theta`` about the image centre (the jaw angle turned with it, pixels
    beyond the image edge repeating it) after, if ``mirror``, flipping u; None where the grasp's pixel would
    leave the image."""
    h, w = t.depth.shape
    depth, u, angle = t.depth, float(t.u), t.angle
    if mirror:
        depth, u, angle = depth[:, ::-1], w - 1 - u, -angle
    c, s = math.cos(theta), math.sin(theta)
    cu, cv = (w - 1) / 2, (h - 1) / 2
    # (u, v) -> R(theta) (u - c) + c, with phi measured from +u towards +v: a turn adds theta to it.
    matrix = np.array([[c, -s, cu - c * cu + s * cv], [s, c, cv - s * cu - c * cv]])
    nu = c * (u - cu) - s * (t.v - cv) + cu
    nv = s * (u - cu) + c * (t.v - cv) + cv
    iu, iv = int(round(nu)), int(round(nv))
    if not (0 <= iu < w and 0 <= iv < h):
        return None
    turned = cv2.warpAffine(np.ascontiguousarray(depth), matrix, (w, h), flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
    angle = math.remainder(angle + theta, math.pi)
    return Transition(turned, iu, iv, max(-math.pi / 2, min(math.pi / 2, angle)), t.reward)


def random_augment(t: Transition, rng: np.random.Generator) -> Transition:
    """A uniformly drawn turn and an even chance of a mirror (up to 8 draws until the pixel stays inside;
    ``t`` itself after that)."""
    for _ in range(8):
        out = augment(t, float(rng.uniform(0, 2 * math.pi)), bool(rng.random() < 0.5))
        if out is not None:
            return out
    return t


class ReplayBuffer:
    """Every grasp of the run, in order; ``save`` writes the ones since the last save as one chunk."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.items: list[Transition] = []
        self.saved = 0

    def __len__(self) -> int:
        return len(self.items)

    def add(self, t: Transition) -> None:
        self.items.append(t)

    def save(self, run: Path) -> None:
        """The grasps since the last save as ``buffer/grasps-<first>.safetensors`` (atomically)."""
        from safetensors.numpy import save_file

        new = self.items[self.saved:]
        if not new:
            return
        folder = Path(run) / CHUNKS
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {"depth": np.stack([t.depth for t in new]).astype(np.float32),
                  "pixel": np.array([[t.u, t.v] for t in new], dtype=np.int64),
                  "angle": np.array([t.angle for t in new], dtype=np.float64),
                  "reward": np.array([t.reward for t in new], dtype=np.float64)}
        path = folder / f"grasps-{self.saved:05d}.safetensors"
        tmp = folder / f".{path.name}.tmp"
        save_file(arrays, str(tmp))
        os.replace(tmp, path)
        self.saved = len(self.items)

    @classmethod
    def load(cls, run: Path, shape: tuple[int, int], count: int) -> ReplayBuffer:
        """The first ``count`` grasps of a run's saved chunks (later chunks, from after the checkpoint, removed);
        a missing, unreadable or short chunk is a one-line error naming it."""
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        buffer = cls(shape)
        folder = Path(run) / CHUNKS
        chunks = sorted(folder.glob("grasps-*.safetensors")) if folder.is_dir() else []
        for path in chunks:
            first = int(path.stem.split("-")[1])
            if first >= count:
                path.unlink()
                continue
            if first != len(buffer):
                raise UserError(f"cannot resume {run}: replay buffer chunk {path.name} starts at grasp {first}, "
                                f"expected {len(buffer)} (a chunk is missing)")
            try:
                a = load_file(str(path))
                items = [Transition(a["depth"][i], int(a["pixel"][i, 0]), int(a["pixel"][i, 1]),
                                    float(a["angle"][i]), float(a["reward"][i])) for i in range(len(a["reward"]))]
            except (SafetensorError, OSError, KeyError, IndexError, ValueError) as exc:
                raise UserError(f"cannot resume {run}: replay buffer chunk {path} is unreadable ({exc})") from None
            if any(t.depth.shape != shape for t in items):
                raise UserError(f"cannot resume {run}: replay buffer chunk {path} holds images of another size")
            buffer.items += items
        if len(buffer) != count:
            raise UserError(f"cannot resume {run}: its replay buffer holds {len(buffer)} grasps, the checkpoint "
                            f"{count}")
        buffer.saved = count
        return buffer
