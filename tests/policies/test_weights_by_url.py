"""Weights by URL: a run folder served over HTTP (loopback) is fetched into the cache, pinned by the SHA-256 of
its weights, refused when the pin does not match, and read from the cache once the server is gone."""

import functools
import hashlib
import http.server
import threading

import pytest

from hybridgrasp.cli import main
from hybridgrasp.errors import UserError
from hybridgrasp.policies.checkpoint import resolve_checkpoint, save_weights
from hybridgrasp.policies.equi import EquiModel, EquiNetConfig, load_equi, model_config


class Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args) -> None:
        """Nothing on stderr (the tests read it)."""


@pytest.fixture
def served(tmp_path, monkeypatch):
    """A tiny equi run under tmp/www/run, served at http://127.0.0.1:PORT/run; the cache under tmp/cache."""
    monkeypatch.setenv("HYBRIDGRASP_CACHE", str(tmp_path / "cache"))
    model = EquiModel(EquiNetConfig(pixel_widths=(2, 2), angle_widths=(2,), crop=16))
    save_weights(tmp_path / "www" / "run", model.state_dict(), model_config(model))
    handler = functools.partial(Quiet, directory=str(tmp_path / "www"))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    digest = hashlib.sha256((tmp_path / "www" / "run" / "model.safetensors").read_bytes()).hexdigest()
    yield f"http://127.0.0.1:{server.server_address[1]}/run", digest, server
    server.shutdown()
    server.server_close()


@pytest.mark.slow
def test_a_pinned_url_is_fetched_then_read_from_the_cache_offline(served, tmp_path):
    url, digest, server = served
    local = resolve_checkpoint(f"{url}#sha256={digest}")
    assert local.is_relative_to(tmp_path / "cache") and (local / "model.safetensors").is_file()
    load_equi(local)
    server.shutdown()
    server.server_close()
    assert resolve_checkpoint(f"{url}#sha256={digest}") == local  # offline: the cached copy, checked again


def test_a_wrong_pin_or_a_bad_url_is_refused_in_one_line(served, tmp_path, capsys):
    url, digest, _ = served
    with pytest.raises(UserError, match="not the pinned"):
        resolve_checkpoint(f"{url}#sha256={'0' * 64}")
    with pytest.raises(UserError, match="sha256=<64 hex digits>"):
        resolve_checkpoint(f"{url}#md5=abc")
    with pytest.raises(UserError, match="does not exist"):
        resolve_checkpoint(url.replace("/run", "/missing"))
    assert not [p for p in (tmp_path / "cache").rglob("*") if p.name == "model.safetensors" and "missing" in str(p)]
    assert main(["evaluate", "--policy", f"equi={url}#sha256={'1' * 64}", "--sim.scene.layout", "pile",
                 "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not the pinned" in err[0] and not (tmp_path / "ev").exists()
