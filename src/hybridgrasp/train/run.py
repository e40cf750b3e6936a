"""What every training run shares: its directory (checkpoints, resume, branch), metrics, the MCAP segment
logs of its rollouts, the evaluation curve and the Rerun stream. No pickles: tensors are safetensors, the
rest JSON."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import torch

from hybridgrasp._version import library_versions, version_differences
from hybridgrasp.config import to_jsonable, write_config
from hybridgrasp.errors import UserError
from hybridgrasp.policies.checkpoint import CONFIG, WEIGHTS, config_text, load_weights, tensor_bytes

OPTIMIZER = "optimizer.safetensors"
STATE = "state.json"
METRICS = "metrics.jsonl"
TRAIN_CONFIG = "train_config.json"
SEEN_OBJECTS = "objects.json"
"""In a run directory: {object set: the objects of it the run learned from (null: all of them)}."""


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer's state dict into tensors (safetensors) and plain JSON (no pickle anywhere)."""
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for pid, slots in state["state"].items():
        for key, value in slots.items():
            if torch.is_tensor(value):
                tensors[f"{pid}.{key}"] = value
            else:
                scalars[f"{pid}.{key}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    slots: dict[int, dict] = {}
    for name, value in {**tensors, **meta["scalars"]}.items():
        pid, key = name.split(".", 1)
        slots.setdefault(int(pid), {})[key] = value
    optimizer.load_state_dict({"state": slots, "param_groups": meta["param_groups"]})


def _staged(run: Path, name: str) -> Path:
    return run / f".{name}.next"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def save_checkpoint(run: Path, files: dict[str, bytes], state: dict) -> None:
    """The files of one checkpoint and its JSON training state, as one commit: each file is staged beside its
    place, then the state, naming each file's SHA-256, replaces the previous one, then the staged files take
    their places. A kill at any moment leaves the previous checkpoint or this one (``settle`` finishes it)."""
    run.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        _staged(run, name).write_bytes(data)
    tmp = _staged(run, STATE)
    digests = {name: _sha256(data) for name, data in files.items()}
    tmp.write_text(json.dumps({**state, "files": digests}, indent=1) + "\n")
    os.replace(tmp, run / STATE)
    for name in files:
        os.replace(_staged(run, name), run / name)


def settle(run: Path, digests: dict[str, str]) -> None:
    """Finish the checkpoint whose state names ``digests`` ({file: SHA-256}; empty for checkpoints written before
    states named their files): its staged files take their places, files staged by a later checkpoint that a kill
    interrupted before its state are dropped, and a file that is not the state's is a one-line error."""
    for path in run.glob(".*.next"):
        name = path.name[1:-len(".next")]
        if digests.get(name) == _sha256(path.read_bytes()):
            os.replace(path, run / name)
        else:
            path.unlink()
    for name, digest in digests.items():
        path = run / name
        if not path.is_file() or _sha256(path.read_bytes()) != digest:
            raise UserError(f"cannot resume {run}: {path} is not the file its {STATE} was checkpointed with "
                            f"({'missing' if not path.is_file() else 'another SHA-256'}; was it replaced?)")


def load_training_state(run: Path, optimizer: torch.optim.Optimizer) -> dict:
    """The JSON training state of a checkpoint, its optimizer restored; a missing, corrupt or mismatched file is
    a one-line error naming it."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not (run / STATE).is_file():
        raise UserError(f"cannot resume {run}: no {STATE} and {OPTIMIZER} (was it ever checkpointed?)")
    try:
        state = json.loads((run / STATE).read_text())
        meta = state.pop("optimizer")
        digests = dict(state.pop("files", {}))
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError, KeyError, TypeError, ValueError):
        raise UserError(f"cannot resume {run}: {run / STATE} is not a training state (corrupt JSON)") from None
    settle(run, digests)
    if not (run / OPTIMIZER).is_file():
        raise UserError(f"cannot resume {run}: no {STATE} and {OPTIMIZER} (was it ever checkpointed?)")
    try:
        tensors = load_file(str(run / OPTIMIZER))
    except (SafetensorError, OSError, ValueError) as exc:
        raise UserError(f"cannot resume {run}: {run / OPTIMIZER} is not a readable safetensors file "
                        f"({str(exc).splitlines()[0]})") from None
    try:
        restore_optimizer(optimizer, tensors, meta)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise UserError(f"cannot resume {run}: {run / OPTIMIZER} does not fit this run's optimizer "
                        f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    return state


def append_metrics(run: Path, row: dict) -> None:
    with open(run / METRICS, "a") as f:
        f.write(json.dumps(row) + "\n")


def read_metrics(run: Path, upto: int | None = None, key: str = "epoch") -> list[dict]:
    """Metric rows of a run, optionally only those with ``key`` < ``upto`` (the checkpointed ones)."""
    path = run / METRICS
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if upto is None or r[key] < upto]


def rewrite_metrics(run: Path, rows: list[dict]) -> None:
    tmp = run / f".{METRICS}.tmp"
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, run / METRICS)


def _flat(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def _defaults(cfg) -> dict:
    fields = dataclasses.fields(cfg)
    return {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
            for f in fields if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}


def check_same_settings(cfg, saved: dict, may_change: tuple[str, ...], action: str) -> None:
    """Refuse to continue a run (resume, branch) with a setting that differs from the one it was started
    with, naming the first: any setting outside ``may_change`` feeds what the run computes, so another value
    would not continue the run but splice two. A setting the saved run predates counts as its default."""
    now, before, default = _flat(to_jsonable(cfg)), _flat(saved), _flat(to_jsonable(_defaults(cfg)))
    for key in sorted(now):
        if key.split(".")[0] not in may_change and now[key] != before.get(key, default.get(key)):
            raise UserError(f"cannot {action} with --{key.replace('_', '-')} {now[key]!r}: "
                            f"the run was started with {before.get(key, default.get(key))!r}")


def dataset_cards(config: dict) -> list[dict]:
    """The ``dataset.json`` cards of the datasets a run's config (its ``train_config.json``) learned from:
    ``--data``, ``--pretrain-batches``, ``--batches`` (and older runs' ``from_batches``); a missing card is
    left out."""
    names = [config.get(k) for k in ("data", "from_batches", "pretrain_batches")] + list(config.get("batches") or ())
    cards = [Path(d) / "dataset.json" for d in names if d]
    return [json.loads(c.read_text()) for c in cards if c.is_file()]


def _log_object_set(path: str) -> str | None:
    """The object set a log's collect (or training) command drew from, as its metadata records it."""
    from hybridgrasp.logs.reader import command_config

    try:
        return command_config(path).get("objects")
    except (UserError, OSError, ValueError):
        return None


def seen_objects(config: dict) -> dict[str, list[str] | None]:
    """The objects a training run (its ``train_config.json``) learned from: those its dataset's episodes held
    (the card's ``object_sets``, or for an older card the object set of each source log), the set its online
    rollouts draw from, and what the run it branched from saw."""
    from hybridgrasp.sim.objects import load_object_set

    seen: dict[str, list[str] | None] = {}
    for card in dataset_cards(config):
        if "object_sets" in card:
            seen.update(card["object_sets"])
        for source in card.get("sources", []) if "object_sets" not in card else []:
            name = _log_object_set(source["path"])
            if name is not None:
                seen.setdefault(name, None)
    online = config.get("online_iterations", 1) if "batches" in config else "iterations" in config or "grasps" in config
    if config.get("objects") and online:  # a policy-gradient run (or an online actor-critic) learns online too
        try:
            seen[load_object_set(config["objects"]).source] = None
        except UserError:
            seen[config["objects"]] = None
    if config.get("branch_from"):
        parent = Path(config["branch_from"]) / SEEN_OBJECTS
        if parent.is_file():
            seen.update(json.loads(parent.read_text()))
    return seen


class RunDir:
    """A training run's directory: weights and optimizer at each checkpoint, the metrics up to it, and the
    rollout logs (``rollouts-<first step>.mcap``) of each interval, so that a killed run resumes exactly."""

    def __init__(self, cfg, kind: str, key: str, may_change) -> None:
        """``may_change``: the settings a resume may give anew, or a function of the saved run's settings and
        the checkpoint's step that says which (a run may lengthen a phase it has not yet left)."""
        self.cfg, self.out, self.kind, self.key, self.may_change = cfg, Path(cfg.out), kind, key, may_change
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.threads = torch.get_num_threads()
        """The intra-op threads this process trains with (recorded with each checkpoint)."""
        self.state: dict = {}
        """The training state of the checkpoint a resumed run goes on from (``checkpoint``'s ``extra`` with it)."""

    def start(self, model, optimizer) -> int | None:
        """The step to go on from when resuming (later metrics and logs dropped); None for a new run."""
        if not (self.cfg.resume and (self.out / STATE).is_file()):
            if self.out.exists() and any(self.out.iterdir()) and not self.cfg.resume:
                raise UserError(f"{self.out} is not empty: pass --resume to continue it, or choose another --out")
            return None
        state = self.state = load_training_state(self.out, optimizer)
        if state.get("algo", self.kind) != self.kind:
            raise UserError(f"cannot resume {self.out} as {self.kind}: it is a {state.get('algo')} run")
        start = int(state[self.key])
        saved = state.get("config", {})
        may_change = self.may_change(saved, start) if callable(self.may_change) else self.may_change
        check_same_settings(self.cfg, saved, may_change, f"resume {self.out}")
        load_weights(self.out, model)
        if state.get("threads", self.threads) != self.threads:
            print(f"warning: resuming {self.out} with {self.threads} training threads where it ran with "
                  f"{state['threads']}: the weights will not be bit for bit an uninterrupted run's (--threads "
                  f"{state['threads']} gives those)", file=sys.stderr)
        if changed := version_differences(state.get("libraries")):
            print(f"warning: resuming {self.out} on other library releases than it ran on ({', '.join(changed)}): "
                  f"the weights may not be bit for bit an uninterrupted run's", file=sys.stderr)
        for first, seg in segments(self.out):
            if first >= start:
                seg.unlink()
        rewrite_metrics(self.out, read_metrics(self.out, upto=start, key=self.key))
        return start

    def branch(self, source: Path, model, optimizer, may_change: tuple[str, ...]) -> int:
        """Go on from the checkpoint kept in ``source`` (``keep``): its weights, optimizer, metrics and the
        rollout logs before it become this run's."""
        state = load_training_state(source, optimizer)
        check_same_settings(self.cfg, state.get("config", {}), may_change, f"branch from {source.parent}")
        load_weights(source, model)
        start = int(state[self.key])
        self.out.mkdir(parents=True, exist_ok=True)
        rewrite_metrics(self.out, read_metrics(source, key=self.key))
        for first, seg in segments(source.parent):
            if first < start:
                shutil.copy2(seg, self.out / seg.name)
        return start

    def prepare(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        write_config(self.cfg, self.out / TRAIN_CONFIG)
        seen = seen_objects(json.loads((self.out / TRAIN_CONFIG).read_text()))
        (self.out / SEEN_OBJECTS).write_text(json.dumps(seen, indent=2) + "\n")

    @property
    def checkpointed(self) -> bool:
        return (self.out / STATE).is_file()

    def checkpoint(self, model, optimizer, step: int, meta: dict, extra: dict | None = None,
                   weights: dict | None = None, also: dict | None = None) -> None:
        """Weights (with ``meta`` in their config.json) and the optimizer and training state (with ``extra``),
        after ``step``, as one commit (``save_checkpoint``); ``weights``: the tensors to keep as the run's weights
        (default: the model's); ``also``: {file name: tensors} of the checkpoint besides (an online or target
        network)."""
        tensors, optimizer_meta = optimizer_tensors(optimizer)
        files = {WEIGHTS: tensor_bytes(model.state_dict() if weights is None else weights),
                 CONFIG: config_text({**meta, self.key: step, "threads": self.threads}).encode(),
                 **{name: tensor_bytes(t) for name, t in (also or {}).items()},
                 OPTIMIZER: tensor_bytes(tensors)}
        save_checkpoint(self.out, files, {**(extra or {}), self.key: step, "algo": self.kind,
                                          "threads": self.threads, "libraries": library_versions(),
                                          "config": to_jsonable(self.cfg), "optimizer": optimizer_meta})

    def keep(self, name: str) -> None:
        """Copy the last checkpoint to ``out/name/`` (replaced whole, atomically), for a later ``branch``; with the
        run's settings and objects, so that ``evaluate`` of the kept checkpoint checks its seeds and objects as the
        run's."""
        tmp, kept = self.out / f".{name}.tmp", self.out / name
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        for file in (WEIGHTS, CONFIG, OPTIMIZER, STATE, METRICS, TRAIN_CONFIG, SEEN_OBJECTS):
            if (self.out / file).is_file():
                shutil.copy2(self.out / file, tmp / file)
        shutil.rmtree(kept, ignore_errors=True)
        os.replace(tmp, kept)

    def metrics(self, upto: int | None = None) -> list[dict]:
        return read_metrics(self.out, upto=upto, key=self.key)

    def append(self, row: dict) -> None:
        append_metrics(self.out, row)


def segments(out: Path) -> list[tuple[int, Path]]:
    """A run's rollout segments (``SegmentLogs``) as (first iteration, path), in order: each holds the iterations
    from its first to the next segment's."""
    return sorted((int(p.stem.split("-")[1]), p) for p in Path(out).glob("rollouts-*.mcap"))


def segments_from(out: Path, iteration: int, stop: int | None = None) -> list[Path]:
    """The segments that can hold iterations at or after ``iteration`` (the last one before it among them), and
    before ``stop`` where given."""
    found = segments(out)
    ends = [first for first, _ in found[1:]] + [None]
    return [path for (first, path), end in zip(found, ends, strict=True)
            if (end is None or end > iteration) and (stop is None or first < stop)]


class SegmentLogs:
    """The run's rollouts as MCAP, one file per checkpoint interval: a kill loses at most one interval."""

    def __init__(self, out: Path, sim, metadata: dict) -> None:
        self.out, self.sim, self.metadata = Path(out), sim, metadata
        self.writer = None

    def open(self, first_step: int) -> None:
        from hybridgrasp.logs.writer import LogWriter

        self.writer = LogWriter(self.out / f"rollouts-{first_step:05d}.mcap", self.sim, self.metadata)

    def write(self, episodes, **fields) -> None:
        """Append episodes, their ``planner``, ``checkpoint`` or ``iteration`` replaced by ``fields``."""
        for episode in episodes:
            self.writer.write(dataclasses.replace(episode, **fields))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class _NoStream:
    def scalars(self, step: int, values: dict) -> None:
        """Nothing to stream without ``--rerun``."""

    def maps(self, step: int, depth, probability, angle) -> None:
        """Nothing to stream without ``--rerun``."""

    def close(self) -> None:
        """Nothing to close."""


def training_stream(enabled: bool, name: str, out: Path, timeline: str):
    """The run's Rerun stream (``--rerun``: ``out/training.rrd``), or one that discards everything."""
    if not enabled:
        return _NoStream()
    from hybridgrasp.viz.training import TrainingStream

    return TrainingStream(name, Path(out) / "training.rrd", timeline)


def run_loop(trainer, spec, cfg, total: int, desc: str) -> int:
    """Iterations ``trainer.start()`` to ``total`` (or --stop-after) with the rollouts of ``spec`` in
    --workers: each ``trainer.iteration(runner, it)`` then ``trainer.checkpoint_after(it, end)``; the logs and
    the stream closed whatever happens. Returns the first iteration run."""
    from tqdm import tqdm

    from hybridgrasp.collect.backends import make_runner

    start = trainer.start()
    end = total if cfg.stop_after is None else min(total, cfg.stop_after)
    with make_runner(spec, cfg.workers, cfg) as runner:
        trainer.logs.open(start)
        try:
            for it in tqdm(range(start, end), desc=desc, unit="it", initial=start, total=total,
                           disable=not cfg.progress, mininterval=1.0):
                trainer.iteration(runner, it)
                trainer.checkpoint_after(it, end)
        finally:
            trainer.logs.close()
            trainer.stream.close()
    return start


def evaluate_greedy(runner, state: dict, it: int, episodes: int, seed: int, logs: SegmentLogs, planner: str,
                    checkpoint: Path, stream, version: int | None = None) -> dict:
    """A learned planner's greedy action after iteration ``it`` on the fixed evaluation scenes: ``eval_success``
    (in clutter the GSR) over ``eval_attempts`` grasps and, in clutter, ``eval_dr``; the rounds logged (as
    ``planner``), the first image's maps streamed. ``state`` is published as ``version`` (default ``it + 1``,
    the version the next iteration's rollouts publish the same weights as): other weights need another one, or
    a worker would keep them."""
    from hybridgrasp.logs.records import clutter_metrics
    from hybridgrasp.policies.base import PlannerSettings

    version = it + 1 if version is None else version
    settings = PlannerSettings(epsilon=0.0, greedy=True, weights=runner.publish(state, version))
    rounds = list(runner.run(list(range(episodes)), settings, seed=seed))
    logs.write(rounds, planner=planner, checkpoint=str(checkpoint), iteration=it)
    first = rounds[0].steps[0]
    stream.maps(it, first.depth, first.position_probability, first.angle)
    trials = [s for e in rounds for s in e.steps]
    out = {"eval_success": sum(s.success for s in trials) / len(trials), "eval_attempts": len(trials)}
    clutter = clutter_metrics(rounds)
    return out if clutter is None else {**out, "eval_dr": clutter["dr"]}
