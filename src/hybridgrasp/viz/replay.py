"""``hybridgrasp viz``: replay logged episodes into Rerun with an explicit blueprint, or as PNG figures."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tyro.conf import Positional

from hybridgrasp.config import Validated
from hybridgrasp.errors import UserError


@dataclass(frozen=True)
class VizConfig(Validated):
    """Replay logged episodes: depth, planned grasp, probability and angle maps, success over time."""

    logs: Positional[tuple[str, ...]]
    """MCAP logs to replay: paths or URLs (anything fsspec opens), globs expanded."""
    episodes: str | None = None
    """Episodes to show, like 0-9,12 (default: all)."""
    save: Path | None = None
    """Write a .rrd file that `rerun FILE.rrd` opens later (works without a display)."""
    spawn: bool = False
    """Open a Rerun viewer."""
    serve: bool = False
    """Serve the recording over gRPC (on --bind, port --port) for a native viewer to connect to, until Ctrl-C."""
    web: bool = False
    """Serve the Rerun web viewer with the recording over HTTP (no display needed; open the printed URL in a
    browser, through `ssh -L` from another machine); Ctrl-C stops it. Also takes .rrd files (`train --rerun`)."""
    port: int = 9090
    """--web: the web viewer's HTTP port, the recording's gRPC proxy on the next one; --serve: the gRPC port."""
    bind: str = "127.0.0.1"
    """--web, --serve: the address to listen on (127.0.0.1: this machine only; 0.0.0.0: every interface)."""
    png: Path | None = None
    """Also write the same content as PNG figures into this directory (one per episode)."""
    json: bool = False
    """Print what was replayed as one JSON object on stdout."""

    def validate(self) -> None:
        if not self.logs:
            raise ValueError("logs must name at least one MCAP file")
        if sum([self.save is not None, self.spawn, self.serve, self.web]) > 1:
            raise ValueError("choose one of --save, --spawn, --serve and --web")
        if self.save is None and not (self.spawn or self.serve or self.web) and self.png is None:
            raise ValueError("nothing to do: give --save OUT.rrd, --spawn, --serve, --web or --png DIR")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 1 <= self.port < 65535:
            raise ValueError(f"port must be an integer in [1, 65534], got {self.port!r}")


def load(logs: tuple[str, ...], selection: str | None):
    """The selected complete episodes of the logs, in file order."""
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.viz.figures import parse_selection

    episodes = list(read_episodes(logs))
    keep = set(parse_selection(selection, [e.episode for e in episodes]))
    chosen = [e for e in episodes if e.episode in keep]
    if not chosen:
        raise UserError(f"no episodes to replay (the logs hold {len(episodes)}; selection {selection!r})")
    return chosen


def _sink(cfg, save: Path | None = None):
    def sink(rec, blueprint) -> None:
        if save is not None:
            save.parent.mkdir(parents=True, exist_ok=True)
            rec.save(str(save), default_blueprint=blueprint)
        elif cfg.spawn:
            rec.spawn(default_blueprint=blueprint)

    return sink


def show(cfg, columns: dict[str, list]) -> dict:
    """Send aligned episode columns to Rerun and/or PNG figures, as the config asks."""
    result = {"episodes": len(next(iter(columns.values()))), "labels": list(columns)}
    if cfg.png is not None:
        from hybridgrasp.viz.png import write_pngs

        result["png"] = [str(p) for p in write_pngs(columns, cfg.png)]
    if cfg.save is not None or cfg.spawn:
        from hybridgrasp.viz.rerun_log import record

        result["steps"] = record(columns, _sink(cfg, cfg.save))
        result["rrd"] = str(cfg.save) if cfg.save else None
    if cfg.web or cfg.serve:
        import tempfile

        from hybridgrasp.viz.rerun_log import record
        from hybridgrasp.viz.web import serve

        def send(url: str) -> None:
            result["steps"] = record(columns, lambda rec, blueprint: rec.connect_grpc(url, default_blueprint=blueprint))

        with tempfile.TemporaryDirectory(prefix="hybridgrasp-web-") as tmp:
            result["web" if cfg.web else "serve"] = serve(send, cfg.bind, cfg.port, Path(tmp) / "rerun.log",
                                                          web=cfg.web)
    return result


def _serve_recordings(cfg: VizConfig) -> tuple[dict, str]:
    """``viz --web FILE.rrd…``: recordings made elsewhere (``train --rerun``, ``viz --save``), served as they are."""
    import tempfile

    from hybridgrasp.viz.web import send_rrds, serve

    missing = [p for p in cfg.logs if not Path(p).is_file()]
    if missing:
        raise UserError(f"recording {missing[0]} does not exist")
    with tempfile.TemporaryDirectory(prefix="hybridgrasp-web-") as tmp:
        result = serve(send_rrds([Path(p) for p in cfg.logs]), cfg.bind, cfg.port, Path(tmp) / "rerun.log")
    return {"web": result, "recordings": [str(p) for p in cfg.logs]}, ""


def run(cfg: VizConfig) -> tuple[dict, str]:
    rrds = [p for p in cfg.logs if Path(p).suffix == ".rrd"]
    if rrds:
        if len(rrds) != len(cfg.logs) or not cfg.web:
            raise UserError("a .rrd recording is served as it is with --web alone (open it natively with "
                            "`rerun FILE.rrd`); give MCAP logs and .rrd files in separate calls")
        return _serve_recordings(cfg)
    episodes = load(cfg.logs, cfg.episodes)
    label = episodes[0].planner
    result = show(cfg, {label: episodes})
    if cfg.web:
        return result, ""
    return result, (f"viz: {result['episodes']} episodes of {label}"
                    + (f" -> {cfg.save}" if cfg.save else "") + (f", PNG in {cfg.png}" if cfg.png else ""))


@dataclass(frozen=True)
class CompareConfig(Validated):
    """Two planners on the same seeds side by side (the paper's Figure 5: H-PG beside GGCNN)."""

    a: Positional[str]
    """First log (e.g. H-PG's evaluation), a path or a URL."""
    b: Positional[str]
    """Second log (e.g. GGCNN's on the same seeds)."""
    episodes: str | None = None
    """Episodes of the first log to show, like 0-9,12 (default: all shared seeds)."""
    save: Path | None = None
    """Write a .rrd file."""
    spawn: bool = False
    """Open a Rerun viewer."""
    serve: bool = False
    """Serve the recording over gRPC (on --bind, port --port) until Ctrl-C."""
    web: bool = False
    """Serve the Rerun web viewer with the recording over HTTP; Ctrl-C stops it."""
    port: int = 9090
    """--web: the web viewer's HTTP port, the recording's gRPC proxy on the next one; --serve: the gRPC port."""
    bind: str = "127.0.0.1"
    """--web, --serve: the address to listen on."""
    png: Path | None = None
    """Also write PNG figures (one per seed) and a Figure 5 grid (one row per object) into this directory."""
    json: bool = False
    """Print what was replayed as one JSON object on stdout."""

    validate = VizConfig.validate

    @property
    def logs(self) -> tuple[str, ...]:
        return (self.a, self.b)


def run_compare(cfg: CompareConfig) -> tuple[dict, str]:
    a, b = load((cfg.a,), cfg.episodes), load((cfg.b,), None)
    by_seed = {e.seed: e for e in b}
    pairs = [(e, by_seed[e.seed]) for e in a if e.seed in by_seed]
    if not pairs:
        raise UserError(f"{cfg.a} and {cfg.b} share no episode seeds: run both planners on the same seeds")
    la, lb = a[0].planner, b[0].planner
    if la == lb:
        la, lb = f"{la}-a", f"{lb}-b"
    columns = {la: [p[0] for p in pairs], lb: [p[1] for p in pairs]}
    figure = None
    if cfg.png is not None:  # before a --web viewer, which runs until Ctrl-C
        from hybridgrasp.viz.png import figure5

        cfg.png.mkdir(parents=True, exist_ok=True)
        figure = str(figure5(columns, cfg.png / "figure5.png"))
    result = show(cfg, columns)
    if figure is not None:
        result["figure5"] = figure
    return result, f"viz compare: {len(pairs)} shared seeds, {la} beside {lb}"
