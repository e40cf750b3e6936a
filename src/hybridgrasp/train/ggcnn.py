"""``hybridgrasp train ggcnn``: supervised GGCNN training on a `dataset ggcnn` set (paper section 5.2)."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridgrasp.config import ThreadOptions, Validated, require_int, require_positive
from hybridgrasp.datasets.ggcnn import read_ggcnn_split
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class TrainGGCNNConfig(Validated, ThreadOptions):
    """Train GGCNN on heuristic successes; saves model.safetensors + config.json every epoch."""

    data: Path
    """A `hybridgrasp dataset ggcnn` directory."""
    out: Path = Path("runs/ggcnn")
    """Run directory: weights, metrics.jsonl, losses.png."""
    epochs: int = 20
    """Epochs (the paper sees the loss settle after 10-15)."""
    batch: int = 32
    """Images per optimisation step."""
    lr: float = 1e-3
    """Adam learning rate."""
    channels: int = 16
    """Feature channels of the network (GG-CNN2 uses 16)."""
    positive_weight: float = 50.0
    """Extra weight of the quality loss on the labelled footprint (about the ratio of empty to labelled
    pixels in a 128 x 128 image with one grasp); ours, the paper is silent."""
    augment: bool = True
    """Random flips and 90-degree turns of each batch (the grasp angle turned with it)."""
    seed: int = 0
    """Seed of initialisation and shuffling."""
    resume: bool = False
    """Continue from the last finished epoch of --out."""
    rerun: bool = False
    """Also stream the losses and a sample quality map to <out>/training.rrd (open it with `rerun`)."""
    progress: bool = True
    """Show a progress bar on stderr."""
    json: bool = False
    """Print the final figures as one JSON object on stdout."""

    def validate(self) -> None:
        require_int("epochs", self.epochs, 1)
        self.validate_threads()
        require_int("batch", self.batch, 1)
        require_int("channels", self.channels, 1, 256)
        require_positive("lr", self.lr)
        if not self.positive_weight >= 0:
            raise ValueError(f"positive_weight must be non-negative, got {self.positive_weight}")


def augment(depth, targets, rng: np.random.Generator):
    """Flip and turn a batch by quarter turns; a flip negates sin 2phi, a quarter turn negates cos and sin."""
    import torch

    k = int(rng.integers(4))
    if k:
        depth, targets = torch.rot90(depth, k, (-2, -1)), torch.rot90(targets, k, (-2, -1))
        if k % 2:
            targets = torch.cat([targets[:, :1], -targets[:, 1:3], targets[:, 3:]], dim=1)
    if rng.random() < 0.5:
        depth, targets = torch.flip(depth, (-1,)), torch.flip(targets, (-1,))
        targets = torch.cat([targets[:, :2], -targets[:, 2:3], targets[:, 3:]], dim=1)
    return depth, targets


def losses(model, depth, targets, positive_weight: float) -> dict:
    """GGCNN's per-map mean squared errors, adapted to one labelled grasp per image: quality pixels on the
    footprint weigh ``1 + positive_weight`` (else a net that predicts zero everywhere is nearly optimal), and
    the angle (cos 2phi, sin 2phi) and width errors count on the footprint only, where they are defined."""
    out = model(depth)
    quality = targets[:, 0]
    weight = 1.0 + positive_weight * quality
    q_loss = (weight * (out[:, 0] - quality) ** 2).sum() / weight.sum()
    mask = quality > 0
    count = mask.sum().clamp(min=1)

    def on_footprint(i: int):
        return (((out[:, i] - targets[:, i]) ** 2) * mask).sum() / count

    angle = on_footprint(1) + on_footprint(2)
    width = on_footprint(3)
    return {"total": q_loss + angle + width, "quality": q_loss, "angle": angle, "width": width}


def _epoch(model, optimizer, depth, targets, cfg: TrainGGCNNConfig, epoch: int, train: bool) -> dict:
    import torch

    from hybridgrasp.policies.nets import preprocess

    rng = np.random.default_rng([cfg.seed, epoch, 0 if train else 1])
    order = rng.permutation(len(depth)) if train else np.arange(len(depth))
    sums, count = {"quality": 0.0, "angle": 0.0, "width": 0.0, "total": 0.0}, 0
    model.train(train)
    for start in range(0, len(order), cfg.batch):
        idx = order[start: start + cfg.batch]
        x, y = preprocess(depth[idx]), torch.from_numpy(targets[idx])
        if train and cfg.augment:
            x, y = augment(x, y, rng)
        with torch.set_grad_enabled(train):
            loss = losses(model, x, y, cfg.positive_weight)
        if train:
            optimizer.zero_grad(set_to_none=True)
            loss["total"].backward()
            optimizer.step()
        for k in sums:
            sums[k] += loss[k].item() * len(idx)
        count += len(idx)
    return {k: v / max(count, 1) for k, v in sums.items()}


def _sample_maps(model, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import torch

    from hybridgrasp.policies.ggcnn import angle_from_maps
    from hybridgrasp.policies.nets import preprocess

    model.eval()
    with torch.inference_mode():
        out = model(preprocess(depth))[0].numpy()
    return np.clip(out[0], 0, None), angle_from_maps(out[1], out[2])


def plot_losses(rows: list[dict], path: Path, title: str = "GGCNN") -> None:
    """The paper's Figure 4: angle and quality losses per epoch, train and validation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] + 1 for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, head in zip(axes, ("angle", "quality"), strict=True):
        ax.plot(epochs, [r[f"train_{head}"] for r in rows], label="train")
        if rows and rows[0].get(f"val_{head}") is not None:
            ax.plot(epochs, [r[f"val_{head}"] for r in rows], label="validation")
        ax.set(xlabel="epoch", ylabel="MSE", title=f"{title}: {head} loss")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


RESUME_MAY_CHANGE = ("out", "resume", "epochs", "rerun", "progress", "json", "threads")
"""Settings a resumed GGCNN run may give anew (each epoch's shuffle is seeded by the epoch alone, so more
epochs continue the same run)."""


def _dataset(data: Path) -> dict:
    """The card of a `dataset ggcnn` directory; one-line errors for anything else."""
    if not (data / "dataset.json").is_file():
        raise UserError(f"{data} is not a GGCNN dataset (no dataset.json; build one with `dataset ggcnn`)")
    try:
        card = json.loads((data / "dataset.json").read_text())
    except json.JSONDecodeError:
        raise UserError(f"{data / 'dataset.json'} is not valid JSON") from None
    if not isinstance(card, dict) or card.get("kind") != "ggcnn":
        raise UserError(f"{data} is a {card.get('kind') if isinstance(card, dict) else None!r} dataset, not a "
                        "GGCNN one")
    return card


def train_ggcnn(cfg: TrainGGCNNConfig) -> dict:
    import torch
    from tqdm import tqdm

    from hybridgrasp.policies.ggcnn import ARCHITECTURE, GGCNN
    from hybridgrasp.train.run import RunDir, training_stream

    card = _dataset(cfg.data)
    train_x, train_y = read_ggcnn_split(cfg.data, "train")
    val_x, val_y = read_ggcnn_split(cfg.data, "val")
    if not len(train_x):
        raise UserError(f"{cfg.data} has no training rows")
    torch.manual_seed(cfg.seed)
    model = GGCNN(cfg.channels)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    run = RunDir(cfg, "ggcnn", "epoch", RESUME_MAY_CHANGE)
    start = run.start(model, optimizer) or 0
    run.prepare()
    meta = {"architecture": ARCHITECTURE, "channels": cfg.channels, "image_size": card["image_size"],
            "dataset": str(cfg.data), "successes": card["successes"]}
    t0, stream = time.perf_counter(), training_stream(cfg.rerun, "ggcnn", cfg.out, "epoch")
    sample = val_x[0] if len(val_x) else train_x[0]
    for epoch in tqdm(range(start, cfg.epochs), desc="train ggcnn", unit="epoch", disable=not cfg.progress,
                      initial=start, total=cfg.epochs):
        tr = _epoch(model, optimizer, train_x, train_y, cfg, epoch, train=True)
        va = _epoch(model, optimizer, val_x, val_y, cfg, epoch, train=False) if len(val_x) else {}
        row = {"epoch": epoch, **{f"train_{k}": v for k, v in tr.items()}, **{f"val_{k}": v for k, v in va.items()}}
        run.checkpoint(model, optimizer, epoch + 1, meta)
        run.append(row)
        stream.scalars(epoch, row)
        if cfg.rerun:
            stream.maps(epoch, sample, *_sample_maps(model, sample))
    stream.close()
    rows = run.metrics()
    plot_losses(rows, cfg.out / "losses.png")
    last = rows[-1] if rows else {}
    return {"out": str(cfg.out), "epochs": cfg.epochs, "train_rows": len(train_x), "val_rows": len(val_x),
            "seconds": time.perf_counter() - t0, **{k: v for k, v in last.items() if k != "epoch"}}


def run(cfg: TrainGGCNNConfig) -> tuple[dict, str]:
    result = train_ggcnn(cfg)
    text = (f"train ggcnn: {result['epochs']} epochs on {result['train_rows']} rows ({result['val_rows']} val) "
            f"-> {result['out']}; last train quality/angle loss {result.get('train_quality', float('nan')):.4f}/"
            f"{result.get('train_angle', float('nan')):.4f}, val {result.get('val_quality', float('nan')):.4f}/"
            f"{result.get('val_angle', float('nan')):.4f}")
    return result, text
