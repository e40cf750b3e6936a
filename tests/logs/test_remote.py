"""Logs and datasets read from URLs: `memory://` and an HTTP server on 127.0.0.1 (one for the module, stopped
at its end) give the episodes the file gives; a truncated remote log reads like a truncated local one."""

import functools
import http.server
import threading
import warnings

import numpy as np
import pytest

fsspec = pytest.importorskip("fsspec")

from hybridgrasp.cli import main  # noqa: E402
from hybridgrasp.collect.stage import CollectConfig, collect  # noqa: E402
from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset, read_pg_rows  # noqa: E402
from hybridgrasp.logs import TruncatedLogWarning, read_episodes  # noqa: E402
from hybridgrasp.sim import SceneConfig, SimConfig  # noqa: E402

SMALL = SimConfig(scene=SceneConfig(image_size=48))


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    root = tmp_path_factory.mktemp("remote")
    collect(CollectConfig(out=root / "h.mcap", policy="heuristic", episodes=5, seed=6, progress=False, sim=SMALL,
                          flush_seconds=0.0))  # a chunk an episode, so a cut keeps the episodes before it
    return root / "h.mcap"


@pytest.fixture(scope="module")
def http_root(log):
    """The log's folder served over HTTP on 127.0.0.1 by a thread of this process."""
    handler = functools.partial(_QuietHandler, directory=str(log.parent))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()
    thread.join(timeout=10)


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        """No access log on the test's stderr."""


def _same(a, b) -> None:
    assert [e.episode for e in a] == [e.episode for e in b] and [e.seed for e in a] == [e.seed for e in b]
    for x, y in zip(a, b, strict=True):
        assert [s.grasp for s in x.steps] == [s.grasp for s in y.steps]
        assert all(np.array_equal(s.depth, t.depth) for s, t in zip(x.steps, y.steps, strict=True))


def test_memory_urls_and_globs_read_like_the_file(log):
    fs = fsspec.filesystem("memory")
    fs.pipe("/logs/a.mcap", log.read_bytes())
    fs.pipe("/logs/b.mcap", log.read_bytes())
    local = list(read_episodes(log))
    _same(list(read_episodes("memory://logs/a.mcap")), local)
    both = list(read_episodes("memory://logs/*.mcap"))
    assert len(both) == 2 * len(local) and str(both[-1].path).endswith("b.mcap")


def test_a_truncated_remote_log_reads_like_a_truncated_local_one(log, tmp_path):
    data = log.read_bytes()
    cut = len(data) // 2  # inside the episodes (the last third is the summary and index)
    (tmp_path / "cut.mcap").write_bytes(data[:cut])
    fsspec.filesystem("memory").pipe("/cut/c.mcap", data[:cut])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        here = list(read_episodes(tmp_path / "cut.mcap"))
        there = list(read_episodes("memory://cut/c.mcap"))
    assert 0 < len(here) < 5
    _same(there, here)
    assert sum(issubclass(w.category, TruncatedLogWarning) for w in caught) == 2


def test_http_logs_feed_logs_info_datasets_and_training_batches(log, http_root, tmp_path, capsys):
    url = f"{http_root}/h.mcap"
    _same(list(read_episodes(url)), list(read_episodes(log)))
    assert main(["logs", "info", url, "--json"]) == 0
    assert '"episodes": 5' in capsys.readouterr().out
    card = build_pg_dataset(PGDatasetConfig(logs=(url,), out=tmp_path / "pg", progress=False))
    assert card["rows"] == 5 and card["sources"][0]["path"] == url
    assert card["sources"][0]["bytes"] == log.stat().st_size
    memory = fsspec.filesystem("memory")
    for file in sorted((tmp_path / "pg").glob("batch-*.parquet")):
        memory.pipe(f"/pg/{file.name}", file.read_bytes())
    rows = read_pg_rows("memory://pg")
    assert np.array_equal(rows["depth"], read_pg_rows(tmp_path / "pg")["depth"])


def test_bad_urls_are_one_line_errors(http_root, capsys):
    for argv, message in ((["logs", "info", f"{http_root}/absent.mcap"], "does not exist"),
                          (["logs", "info", "memory://nothing/*.mcap"], "matches nothing"),
                          (["logs", "info", "nosuchscheme://x/y.mcap"], "cannot open")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
