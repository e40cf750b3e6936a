"""Logging replayed episodes into a Rerun recording (imported only by viz code)."""

from __future__ import annotations

import numpy as np

from hybridgrasp.viz.figures import angle_colors, colormap, depth_range, jaw_sizes, jaw_strips

OK, FAIL = (40, 220, 60), (240, 50, 30)


def blueprint(labels: list[str]):
    """An explicit layout (never Rerun's automatic one): per planner, depth with the grasp over it, then the
    probability and angle maps; below, success and reward over time and the episode's description."""
    import rerun.blueprint as rrb

    columns = [
        rrb.Vertical(
            rrb.Spatial2DView(name=f"{label}: depth and planned grasp", origin=f"/{label}/camera"),
            rrb.Horizontal(
                rrb.Spatial2DView(name=f"{label}: position probability",
                                  origin=f"/{label}/policy/position_probability"),
                rrb.Spatial2DView(name=f"{label}: angle", origin=f"/{label}/policy/angle"),
            ),
            row_shares=[3, 2],
        )
        for label in labels
    ]
    bottom = rrb.Horizontal(rrb.TimeSeriesView(name="success and reward", origin="/metrics"),
                            rrb.TextDocumentView(name="episode", origin="/info"), column_shares=[2, 1])
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*columns), bottom, row_shares=[4, 1]), collapse_panels=True)


def log_step(rec, label: str, episode, step) -> None:
    """One grasp step of one planner under ``/label/...``, ``/metrics/label/...`` and ``/info/label``."""
    import rerun as rr

    half_open, pad = jaw_sizes(episode.env)
    color = OK if step.success else FAIL
    rec.log(f"/{label}/camera/depth", rr.DepthImage(step.depth, meter=1.0, colormap="viridis",
                                                     depth_range=depth_range(step.depth, episode.env)))
    clutter = episode.layout != "single"
    took = (step.object_name or "nothing") if clutter else None
    rec.log(f"/{label}/camera/grasp", rr.LineStrips2D(jaw_strips(step.grasp, half_open, pad), colors=color,
                                                       radii=0.6, labels=["", "", took] if clutter else None,
                                                       show_labels=clutter))
    rec.log(f"/{label}/camera/grasp_centre", rr.Points2D([[step.grasp.u + 0.5, step.grasp.v + 0.5]], colors=color,
                                                          radii=1.2))
    if any(s.tried for s in episode.steps):  # a look-ahead planner's probes, green where one lifted an object
        rec.log(f"/{label}/camera/tried", rr.Points2D([[t.grasp.u + 0.5, t.grasp.v + 0.5] for t in step.tried],
                                                       colors=[OK if t.success else FAIL for t in step.tried],
                                                       radii=0.8))
    if step.position_probability is not None:
        rec.log(f"/{label}/policy/position_probability", rr.Image(colormap(step.position_probability, "inferno")))
    if step.angle is not None:
        rec.log(f"/{label}/policy/angle", rr.Image(angle_colors(step.angle)))
    rec.log(f"/metrics/{label}/success", rr.Scalars(float(step.success)))
    rec.log(f"/metrics/{label}/reward", rr.Scalars(step.reward))
    outcome = "success" if step.success else f"failure ({step.failure})"
    text = (f"**{label}**: planner `{episode.planner}`, episode {episode.episode} (seed {episode.seed})\n\n"
            f"objects: {', '.join(episode.objects)}\n\n"
            f"grasp u={step.grasp.u} v={step.grasp.v} phi={np.degrees(step.grasp.angle):.1f} deg "
            f"({step.source}): {outcome}")
    if clutter:
        rec.log(f"/metrics/{label}/objects_left", rr.Scalars(float(len(step.objects) - step.success)))
        text += (f"\n\nattempt {step.step + 1} of the round; in the bin: {', '.join(step.objects)}; "
                 f"{'took' if step.success else 'touched'}: {step.object_name or 'nothing'}")
        if step is episode.steps[-1]:
            text += (f"\n\nround over: cleared {', '.join(episode.cleared) or 'none'} "
                     f"({len(episode.cleared)} of {episode.placed})"
                     + (f"; lost {', '.join(episode.lost)}" if episode.lost else ""))
    rec.log(f"/info/{label}", rr.TextDocument(text, media_type="text/markdown"))


def record(columns: dict[str, list], sink) -> int:
    """Log aligned episode lists (one list per label) into a new recording; ``sink(rec, blueprint)`` saves,
    spawns or serves it. Returns the number of steps logged per label."""
    import rerun as rr

    rec = rr.RecordingStream("hybridgrasp")
    labels = list(columns)
    sink(rec, blueprint(labels))
    tick = 0
    for row in zip(*columns.values(), strict=True):
        for k in range(max(len(e.steps) for e in row)):
            rec.set_time("episode", sequence=row[0].episode)
            rec.set_time("step", sequence=tick)
            rec.set_time("attempt", sequence=k)
            for label, episode in zip(labels, row, strict=True):
                if k < len(episode.steps):
                    log_step(rec, label, episode, episode.steps[k])
            tick += 1
    rec.flush()
    return tick
