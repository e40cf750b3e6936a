"""`evaluate data-efficiency`: nested subsets of one log train each method; one table, one figure."""

import json

import pytest

from hybridgrasp.sim import SceneConfig, SimConfig

pytestmark = pytest.mark.slow
TINY = SimConfig(scene=SceneConfig(image_size=32))


def test_each_size_reads_its_first_episodes_trains_every_method_and_reruns_skip(tmp_path):
    from data_efficiency import DataEfficiencyConfig, data_efficiency

    from hybridgrasp.collect.stage import CollectConfig, collect

    collect(CollectConfig(out=tmp_path / "h.mcap", episodes=8, seed=3, progress=False, sim=TINY))
    cfg = DataEfficiencyConfig(logs=(str(tmp_path / "h.mcap"),), sizes=(4, 8), out=tmp_path / "de", hac_iterations=2,
                               hpg_iterations=1, ggcnn_epochs=1, trials=2, seeds=1, workers=1, progress=False,
                               sim=TINY)
    result = data_efficiency(cfg)
    assert [(r["episodes"], r["method"]) for r in result["rows"]] == [
        (n, m) for n in (4, 8) for m in ("hac", "ggcnn", "hpg")]
    for n in (4, 8):
        card = json.loads((tmp_path / "de" / f"n{n}" / "pg-data" / "dataset.json").read_text())
        assert card["episodes_read"] == n and card["rows"] == n  # single grasps: one row an episode
        assert json.loads((tmp_path / "de" / f"n{n}" / "ggcnn-data" / "dataset.json").read_text())[
            "episodes_read"] <= n
    assert (tmp_path / "de" / "figure.png").stat().st_size > 10_000
    assert "| 8 |" in (tmp_path / "de" / "table.md").read_text()
    reference = result["reference"]  # the logs' planner, once, on the same scenes: the figure's dashed line
    assert reference["method"] == "heuristic" and reference["trials"] == 2
    assert f"{100 * reference['mean']:.1f} ±" in (tmp_path / "de" / "table.md").read_text()
    marker = tmp_path / "de" / "n4" / "hac.done.json"
    before = marker.stat().st_mtime_ns
    assert data_efficiency(cfg)["rows"] == result["rows"] and marker.stat().st_mtime_ns == before
