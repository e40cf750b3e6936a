"""The final-seed ledger: final seeds apart from the development ones, one entry per configuration, refusals,
and a reproduction that must match."""

import json

import pytest

from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.ledger import read_ledger, weights_digest
from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate
from hybridgrasp.seeds import DEVELOPMENT_BASE, FINAL_BASE
from hybridgrasp.sim import SceneConfig, SimConfig

SMALL = SimConfig(scene=SceneConfig(image_size=48))


def test_final_seeds_are_apart_from_the_development_ones_and_a_custom_base_is_refused():
    dev, final = EvaluateConfig(trials=(100,)), EvaluateConfig(trials=(100,), final=True)
    assert dev.seed_values(100)[0] == DEVELOPMENT_BASE + 100_000
    assert final.seed_values(100) == [FINAL_BASE + 100_000 + s for s in range(5)]
    assert not set(dev.seed_values(100)) & set(final.seed_values(100))
    with pytest.raises(ValueError, match="seed-base"):
        EvaluateConfig(final=True, seed_base=5)
    with pytest.raises(ValueError, match="--final"):
        EvaluateConfig(reproduces=True)


def test_weights_digest_is_the_sha256_of_the_weights(tmp_path):
    (tmp_path / "model.safetensors").write_bytes(b"abc")
    assert weights_digest(tmp_path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    assert weights_digest(None) is None
    with pytest.raises(UserError, match="no weights"):
        weights_digest(tmp_path / "missing")


@pytest.mark.slow
def test_a_final_evaluation_is_recorded_once_and_a_reproduction_must_match(tmp_path):
    ledger = tmp_path / "ledger.jsonl"
    cfg = dict(policy=("heuristic",), trials=(3,), seeds=1, sim=SMALL, final=True, ledger=ledger, progress=False)
    evaluate(EvaluateConfig(out=tmp_path / "a", **cfg))
    [entry] = read_ledger(ledger)
    results = json.loads((tmp_path / "a" / "results.json").read_text())
    assert entry["policy"] == "heuristic" and entry["digest"] is None
    assert entry["protocol"]["seeds"] == [FINAL_BASE + 3000] and entry["protocol"]["per_seed"] == 3
    assert entry["results"]["success"]["mean"] == results["cells"][0]["mean"]
    assert entry["outcomes"].endswith("outcomes/heuristic-n3.json")
    with pytest.raises(UserError, match="already in"):
        evaluate(EvaluateConfig(out=tmp_path / "b", **cfg))
    assert not (tmp_path / "b").exists()  # refused before anything ran
    evaluate(EvaluateConfig(out=tmp_path / "c", reproduces=True, **cfg))  # the same seeds give the same numbers
    assert len(read_ledger(ledger)) == 1
    entry["results"]["success"]["mean"] = -1.0
    ledger.write_text(json.dumps(entry) + "\n")
    with pytest.raises(UserError, match="did not reproduce"):
        evaluate(EvaluateConfig(out=tmp_path / "d", reproduces=True, **cfg))
    with pytest.raises(UserError, match="holds no entry"):
        evaluate(EvaluateConfig(out=tmp_path / "e", reproduces=True, **{**cfg, "trials": (2,)}))
