"""The actor-agreement diagnostic: a hybrid actor's greedy pixel and mean angle against logged successes."""

import math

import numpy as np
import pytest
import torch

from hybridgrasp.policies.hpg import HybridActor, wrap
from hybridgrasp.policies.nets import preprocess


def test_agreement_measures_pixel_and_angle_against_logged_successes(tmp_path):
    """Logged grasps made from the actor's own argmax and mean (one angle turned 30 degrees, one pixel moved
    3 px, one failure that must be ignored): the figures come out as constructed."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from agreement import AgreementConfig, agreement

    from hybridgrasp.policies.checkpoint import save_weights
    from hybridgrasp.policies.hpg import ARCHITECTURE

    torch.manual_seed(2)
    model = HybridActor().eval()
    save_weights(tmp_path / "run", model.state_dict(), {"architecture": ARCHITECTURE, "hidden": 64})
    depth = np.random.default_rng(0).random((4, 32, 32), dtype=np.float32) * 0.05 + 0.5
    with torch.no_grad():
        logits, mean = model(preprocess(depth))
    best = logits.argmax(1).numpy()
    angle = mean.gather(1, torch.as_tensor(best)[:, None])[:, 0].numpy().astype(np.float64)
    pixel = best.copy()
    angle[1] = float(wrap(torch.tensor(angle[1] + math.radians(30))))  # the mean at the logged pixel is 30 deg off
    pixel[2] = best[2] + 3 if best[2] % 32 < 29 else best[2] - 3  # 3 px along u
    angle[2] = float(mean[2, pixel[2]])
    (tmp_path / "pg").mkdir()
    pq.write_table(pa.table({"image_height": [32] * 4, "image_width": [32] * 4,
                             "depth": [d.reshape(-1).tolist() for d in depth], "pixel": pixel.tolist(),
                             "angle": angle.tolist(), "reward": [1.0, 1.0, 1.0, 0.0],
                             "object": ["a", "b", "a", "a"]}), tmp_path / "pg" / "batch-00000.parquet")
    result = agreement(AgreementConfig(run=tmp_path / "run", batches=tmp_path / "pg"))
    assert result["n"] == 3
    assert result["per_object"]["b"]["angle_median_deg"] == pytest.approx(30, abs=0.01)
    assert result["per_object"]["a"]["n"] == 2 and result["per_object"]["a"]["angle_median_deg"] < 0.01
    assert result["per_object"]["a"]["pixel_median_px"] == pytest.approx(1.5)  # 0 and 3 px
