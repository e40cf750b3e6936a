"""The ``hybridgrasp`` console script: one subcommand per stage, each generated from its stage's config.

Every command is ``(words..., config dataclass, runner)``: tyro builds the options (with each field's
docstring as help) from the dataclass; the runner is imported only when the command runs, so heavy
stages (torch, rerun) cost nothing to the others.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import sys
from dataclasses import dataclass

import tyro

from hybridgrasp._version import __version__
from hybridgrasp.config import deferred_validation, validate_tree
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class Command:
    words: tuple[str, ...]
    config: str
    """module:Class of the frozen config dataclass."""
    runner: str
    """module:function taking the config and returning (result dict, human-readable text)."""
    summary: str
    presets: str | None = None
    """module:function(config class, name) giving the defaults of ``--recipe name``."""


COMMANDS: tuple[Command, ...] = (
    Command(("collect",), "hybridgrasp.collect.stage:CollectConfig", "hybridgrasp.collect.stage:run",
            "roll out a planner and record every grasp to MCAP"),
    Command(("dataset", "ggcnn"), "hybridgrasp.datasets.ggcnn:GGCNNDatasetConfig", "hybridgrasp.datasets.ggcnn:run",
            "a GGCNN training set (Parquet) from the successful grasps in MCAP logs"),
    Command(("dataset", "pg"), "hybridgrasp.datasets.pg:PGDatasetConfig", "hybridgrasp.datasets.pg:run",
            "H-PG batches (Parquet) from MCAP logs, for offline policy-gradient training"),
    Command(("train", "ggcnn"), "hybridgrasp.train.ggcnn:TrainGGCNNConfig", "hybridgrasp.train.ggcnn:run",
            "train GGCNN on a GGCNN dataset (model.safetensors + config.json)"),
    Command(("train", "hpg"), "hybridgrasp.train.recipes:TrainHPGConfig", "hybridgrasp.train.hpg:run_hpg",
            "train the hybrid policy with H-PG (Eq. 6, then frozen encoder and Eq. 7)",
            "hybridgrasp.train.recipes:preset"),
    Command(("train", "vpg"), "hybridgrasp.train.recipes:TrainVPGConfig", "hybridgrasp.train.hpg:run_vpg",
            "train the hybrid policy with Vanilla-PG (Eq. 6 throughout)", "hybridgrasp.train.recipes:preset"),
    Command(("train", "hac"), "hybridgrasp.train.hac:TrainHACConfig", "hybridgrasp.train.hac:run",
            "train the hybrid actor-critic off-policy from logged grasps (every attempt, failures included)",
            "hybridgrasp.train.hac:hac_preset"),
    Command(("train", "equi"), "hybridgrasp.train.equi:TrainEquiConfig", "hybridgrasp.train.equi:run",
            "train the equivariant hybrid learner online from its own grasps in clutter, from scratch",
            "hybridgrasp.train.equi:equi_preset"),
    Command(("train", "curves"), "hybridgrasp.train.curves:CurvesConfig", "hybridgrasp.train.curves:run",
            "learning curves: Figure 3 for H-PG and Vanilla-PG runs, a band over train equi runs with baselines"),
    Command(("evaluate",), "hybridgrasp.evaluate.stage:EvaluateConfig", "hybridgrasp.evaluate.stage:run",
            "Table 1 or clutter rounds for any planners, recorded to MCAP; --final: the final seeds, into the ledger"),
    Command(("evaluate", "paired"), "hybridgrasp.evaluate.paired:PairedConfig", "hybridgrasp.evaluate.paired:run",
            "two evaluated methods grasp by grasp on the same scenes (exact McNemar test), or pairs of them pooled"),
    Command(("evaluate", "runs"), "hybridgrasp.evaluate.runs:RunsConfig", "hybridgrasp.evaluate.runs:run",
            "one method's training runs evaluated on the same seeds: mean ± std over the runs, and each run"),
    Command(("reproduce",), "hybridgrasp.evaluate.reproduce:ReproduceConfig", "hybridgrasp.evaluate.reproduce:run",
            "the whole pipeline to REPORT.md: Table 1 and Figures 3-5 (smoke or paper scale)"),
    Command(("plan",), "hybridgrasp.evaluate.plan:PlanConfig", "hybridgrasp.evaluate.plan:run",
            "one grasp for a depth image from your own calibrated camera, as JSON and a picture"),
    Command(("viz",), "hybridgrasp.viz.replay:VizConfig", "hybridgrasp.viz.replay:run",
            "replay logged episodes in Rerun (depth, grasp, probability maps) or as PNG"),
    Command(("viz", "compare"), "hybridgrasp.viz.replay:CompareConfig", "hybridgrasp.viz.replay:run_compare",
            "two planners on the same seeds side by side (Figure 5)"),
    Command(("objects", "import"), "hybridgrasp.sim.objects_cli:ImportConfig", "hybridgrasp.sim.objects_cli:run_import",
            "your meshes (OBJ, STL, PLY, GLB) or the YCB scans as an object set -> <name>/model.urdf"),
    Command(("objects", "list"), "hybridgrasp.sim.objects_cli:ListConfig", "hybridgrasp.sim.objects_cli:run_list",
            "what an object set holds: name, mass, size"),
    Command(("objects", "show"), "hybridgrasp.sim.objects_cli:ShowConfig", "hybridgrasp.sim.objects_cli:run_show",
            "one object dropped in the bin, as a depth PNG"),
    Command(("logs", "info"), "hybridgrasp.logs.info:LogsInfoConfig", "hybridgrasp.logs.info:run",
            "episodes, planners, success per object, size and clean finish of MCAP logs (--digest: per-topic digests)"),
    Command(("bench", "sim"), "hybridgrasp.bench.sim:BenchSimConfig", "hybridgrasp.bench.sim:run",
            "complete grasp trials per second and success rate"),
    Command(("bench", "dataset"), "hybridgrasp.bench.dataset:BenchDatasetConfig", "hybridgrasp.bench.dataset:run",
            "episodes per second of building a dataset from MCAP logs"),
    Command(("bench", "equi"), "hybridgrasp.bench.equi:BenchEquiConfig", "hybridgrasp.bench.equi:run",
            "the equivariant learner: online training grasps per second and planned images per second"),
    Command(("bench", "model"), "hybridgrasp.bench.model:BenchModelConfig", "hybridgrasp.bench.model:run",
            "images per second of the H-PG network, inference and training"),
)


def _load(ref: str):
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


def _usage(prefix: tuple[str, ...]) -> str:
    rows = [c for c in COMMANDS if c.words[: len(prefix)] == prefix]
    width = max(len(" ".join(c.words)) for c in rows)
    lines = [f"usage: hybridgrasp {' '.join(prefix) + ' ' if prefix else ''}COMMAND [OPTIONS]   "
             f"(hybridgrasp {__version__})", "", "commands:"]
    lines += [f"  {' '.join(c.words):<{width}}  {c.summary}" for c in rows]
    lines += ["", "Run 'hybridgrasp COMMAND --help' for a command's options."]
    return "\n".join(lines)


def _flag(argv: list[str], name: str) -> str | None:
    """The value given to ``--name`` (``--name V`` or ``--name=V``), the last one if repeated."""
    value = None
    for i, word in enumerate(argv):
        if word == name and i + 1 < len(argv):
            value = argv[i + 1]
        elif word.startswith(name + "="):
            value = word.split("=", 1)[1]
    return value


def _config(command: Command, args: list[str]):
    """The command's config from its arguments; a named recipe's settings are the defaults they override."""
    cls = _load(command.config)
    name = _flag(args, "--recipe") if command.presets else None
    if command.presets and name is None:  # the recipe --recipe defaults to: its settings are the defaults too
        name = next(f.default for f in dataclasses.fields(cls) if f.name == "recipe")
    default = _load(command.presets)(cls, name) if name is not None else None
    return parse(cls, args, "hybridgrasp " + " ".join(command.words), default)


def parse(cls, args: list[str], prog: str, default=None):
    """tyro's parse of ``args`` into ``cls``; an option it cannot parse is a ``UserError`` of one line (tyro's
    own message, out of the box it draws), ``--help`` is printed as tyro prints it."""
    import contextlib
    import io

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=args, default=default, prog=prog)
    except SystemExit as exc:
        if not exc.code:
            sys.stderr.write(captured.getvalue())
            raise
        raise UserError(_parse_error(captured.getvalue())) from None


def _parse_error(box: str) -> str:
    """The first paragraph of tyro's error box as one line: 'Error parsing --x: ...', 'Unrecognized options ...'."""
    text, started = [], False
    for raw in box.splitlines():
        if raw.lstrip().startswith(("╭", "╰")):  # the box's top (its title) and bottom
            continue
        line = raw.strip(" │─\t")
        if not line or set(line) <= set("─ "):
            if started:
                break
            continue
        started = True
        text.append(line)
    return " ".join(text) or "could not parse the options (see --help)"


def error_line(exc: BaseException) -> str:
    """One line for a user's error: the message, or for an operating-system error the path and its cause in words
    (a parent that is a file, a full disk, a refused permission) instead of Python's ``[Errno N]`` text."""
    import errno

    if isinstance(exc, OSError) and not isinstance(exc, UserError) and exc.strerror:
        causes = {errno.ENOTDIR: "a parent of it is a file, not a folder", errno.EISDIR: "it is a folder",
                  errno.ENOSPC: "the disk is full", errno.EACCES: "permission denied",
                  errno.ENOENT: "no such file or folder", errno.EROFS: "the file system is read-only"}
        cause = causes.get(exc.errno, exc.strerror.lower())
        if exc.errno == errno.EEXIST and exc.filename and os.path.isfile(exc.filename):
            cause = "a file stands where a folder is needed"
        return f"{exc.filename}: {cause}" if exc.filename else cause
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def script(config: type, runner, argv: list[str] | None = None) -> int:
    """Run ``runner(config)`` from a script's command line as the ``hybridgrasp`` commands run (tyro options from
    the config's fields, one-line errors, exit status 2): how the scripts under experiments/ take their options."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        with deferred_validation():
            cfg = parse(config, argv, os.path.basename(sys.argv[0]))
        validate_tree(cfg)
        result, text = runner(cfg)
    except (UserError, ValueError, OSError) as exc:
        print(f"error: {error_line(exc)}", file=sys.stderr)
        return 2
    if getattr(cfg, "json", False):
        print(json.dumps(result))
    elif text:
        print(text)
    return 0


def _match(argv: list[str]) -> Command | None:
    for command in sorted(COMMANDS, key=lambda c: -len(c.words)):
        if tuple(argv[: len(command.words)]) == command.words:
            return command
    return None


def main(argv: list[str] | None = None) -> int:
    try:
        code = _main(argv)
        sys.stdout.flush()  # inside the try: a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:  # `hybridgrasp … | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _match(argv)
    if command is None:
        prefix = tuple(w for w in argv if not w.startswith("-"))[:1]
        known = any(c.words[:1] == prefix for c in COMMANDS)
        asks_help = bool(argv) and argv[0] in ("-h", "--help") or known and argv[1:] in ([], ["-h"], ["--help"])
        if not argv or asks_help:  # `hybridgrasp`, `hybridgrasp --help`, `hybridgrasp dataset [--help]`
            print(_usage(prefix if known else ()))
            return 0 if argv else 2
        if argv and argv[0] == "--version":
            print(__version__)
            return 0
        print(f"hybridgrasp: error: unknown command {' '.join(argv[:2])!r}\n\n{_usage(prefix if known else ())}",
              file=sys.stderr)
        return 2
    rest = argv[len(command.words):]
    try:
        with deferred_validation():
            config = _config(command, rest)
        validate_tree(config)
        if getattr(config, "print_config", False):
            from hybridgrasp.config import to_jsonable

            print(json.dumps({k: v for k, v in to_jsonable(config).items() if k != "print_config"}, indent=2))
            return 0
        result, text = _load(command.runner)(config)
    except BrokenPipeError:
        raise
    except (UserError, ValueError, OSError) as exc:
        print(f"hybridgrasp: error: {error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hybridgrasp: interrupted", file=sys.stderr)
        return 130
    if getattr(config, "json", False):
        print(json.dumps(result))
    elif text:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
