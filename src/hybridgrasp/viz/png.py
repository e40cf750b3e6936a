"""The replayed content as PNG figures (matplotlib), for readers without Rerun; also the Figure 5 grid."""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

from hybridgrasp.viz.figures import depth_range, jaw_sizes, jaw_strips


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_grasp(ax, episode, step) -> None:
    """The step's depth image, the grasps a look-ahead planner tried on it (a cross where the probe failed, a
    ring where one lifted an object elsewhere than the executed grasp: ``dagger``'s teacher label) and the
    executed grasp's jaws, green or red by its outcome."""
    half_open, pad = jaw_sizes(episode.env)
    lo, hi = depth_range(step.depth, episode.env)
    ax.imshow(step.depth, cmap="viridis_r", vmin=lo, vmax=hi)
    failed = [t.grasp for t in step.tried if not t.success]
    if failed:
        ax.plot([g.u for g in failed], [g.v for g in failed], "x", color="red", markersize=4, markeredgewidth=1)
    label = [t.grasp for t in step.tried if t.success and t.grasp != step.grasp]
    if label:
        ax.plot([g.u for g in label], [g.v for g in label], "o", markerfacecolor="none", markeredgecolor="lime",
                markersize=7, markeredgewidth=1.5)
    color = "lime" if step.success else "red"
    for strip in jaw_strips(step.grasp, half_open, pad):
        ax.plot(strip[:, 0] - 0.5, strip[:, 1] - 0.5, color=color, linewidth=2)
    ax.plot([step.grasp.u], [step.grasp.v], "o", color=color, markersize=3)


def draw_step(axes, label: str, episode, step) -> None:
    """Three panels of one step: depth with the planned grasp, position probability, angle map."""
    ax = axes[0]
    draw_grasp(ax, episode, step)
    outcome = "success" if step.success else step.failure
    ax.set_title(f"{label}: {step.object_name or episode.objects[0]}, {outcome}", fontsize=8)
    panels = ((step.position_probability, "inferno", None, "position probability"),
              (step.angle, "twilight", (-math.pi / 2, math.pi / 2), "angle"))
    for ax, (image, cmap, limits, title) in zip(axes[1:], panels, strict=True):
        if image is None:
            ax.text(0.5, 0.5, "no map", ha="center", va="center", transform=ax.transAxes)
        else:
            lo, hi = limits or (None, None)
            ax.imshow(image, cmap=cmap, vmin=lo, vmax=hi)
        ax.set_title(f"{label}: {title}", fontsize=8)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])


def _took(step) -> str:
    if step.success:
        return f"took {step.object_name}"
    return f"{step.failure}" + (f" ({step.object_name})" if step.object_name else "")


def round_strip(labels: Iterable[str], row: tuple, path: Path) -> Path:
    """A clutter round as a strip: per label, its episode of ``row``: the depth and planned grasp of each
    attempt left to right, each titled with what the grasp took (or why it failed), the round's outcome."""
    plt = _matplotlib()
    width = max(len(e.steps) for e in row)
    fig, axes = plt.subplots(len(row), width, figsize=(2.3 * width, 2.7 * len(row)), squeeze=False)
    for ax_row, (label, episode) in zip(axes, zip(labels, row, strict=True), strict=True):
        for k, ax in enumerate(ax_row):
            ax.set_xticks([])
            ax.set_yticks([])
            if k >= len(episode.steps):
                ax.axis("off")
                continue
            step = episode.steps[k]
            draw_grasp(ax, episode, step)
            ax.set_title(f"{k + 1}: {_took(step)}", fontsize=7)
        ax_row[0].set_ylabel(f"{label}\ncleared {len(episode.cleared)}/{episode.placed}"
                             + (f", lost {len(episode.lost)}" if episode.lost else ""), fontsize=8)
    first = row[0]
    fig.suptitle(f"round {first.episode} (seed {first.seed}): {', '.join(first.objects)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def write_pngs(columns: dict[str, list], out: Path) -> list[Path]:
    """One PNG per episode row and step: for each label, its three panels of that step; a clutter round is one
    strip per round instead (``round_strip``)."""
    plt = _matplotlib()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for row in zip(*columns.values(), strict=True):
        if row[0].layout != "single":
            paths.append(round_strip(columns, row, out / f"round-{row[0].episode:05d}.png"))
            continue
        for k in range(max(len(e.steps) for e in row)):
            fig, axes = plt.subplots(len(row), 3, figsize=(9, 3.1 * len(row)), squeeze=False)
            for ax_row, (label, episode) in zip(axes, zip(columns, row, strict=True), strict=True):
                if k < len(episode.steps):
                    draw_step(ax_row, label, episode, episode.steps[k])
            fig.tight_layout()
            path = out / f"episode-{row[0].episode:05d}-step-{k:02d}.png"
            fig.savefig(path, dpi=110, bbox_inches="tight")
            plt.close(fig)
            paths.append(path)
    return paths


def figure5(columns: dict[str, list], path: Path, per_object: int = 1) -> Path:
    """The paper's Figure 5 grid: one row per object, each label's depth + grasp and probability map."""
    plt = _matplotlib()
    labels = list(columns)
    rows, seen = [], {}
    for row in zip(*columns.values(), strict=True):
        name = row[0].objects[0]
        if seen.get(name, 0) < per_object:
            seen[name] = seen.get(name, 0) + 1
            rows.append(row)
    rows.sort(key=lambda r: r[0].objects[0])
    fig, axes = plt.subplots(len(rows), 3 * len(labels), figsize=(3 * 3 * len(labels), 2.8 * len(rows)),
                             squeeze=False)
    for ax_row, row in zip(axes, rows, strict=True):
        for j, (label, episode) in enumerate(zip(labels, row, strict=True)):
            draw_step(ax_row[3 * j: 3 * j + 3], label, episode, episode.steps[0])
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
