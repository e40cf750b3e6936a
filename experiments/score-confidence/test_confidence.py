"""``evaluate confidence``: a planner's own score at its logged grasps, and the AUC of it against the outcome."""

import json
import shutil

import numpy as np
import pytest
import torch
from confidence import ConfidenceConfig, auc, run

from hybridgrasp.cli import script
from hybridgrasp.errors import UserError
from hybridgrasp.evaluate.stage import EvaluateConfig, evaluate
from hybridgrasp.sim import SceneConfig, SimConfig

SMALL = SimConfig(scene=SceneConfig(image_size=48))


def test_auc_by_hand():
    assert auc(np.array([3.0, 2.0]), np.array([1.0]))[0] == 1.0
    assert auc(np.array([1.0]), np.array([2.0, 3.0]))[0] == 0.0
    assert auc(np.array([1.0, 3.0]), np.array([2.0, 2.0]))[0] == 0.5
    assert auc(np.array([2.0]), np.array([2.0]))[0] == 0.5  # a tie counts one half
    with pytest.raises(UserError, match="needs both"):
        auc(np.array([1.0]), np.array([]))


@pytest.mark.slow
def test_confidence_scores_each_logged_grasp_with_the_named_checkpoint(tmp_path, untrained_hpg, capsys):
    """The heuristic's grasps (successes and failures) scored by an untrained H-PG actor: each score is the
    actor's pi(p|s) at the logged pixel, the AUC the pairwise count over them; a planner without a score, and
    logs without a success, are refused in one line."""

    ev = tmp_path / "ev"
    evaluate(EvaluateConfig(policy=("heuristic", f"hpg={untrained_hpg}"), trials=(12,), seeds=1, out=ev,
                            progress=False, sim=SMALL))
    assert script(ConfidenceConfig, run, [f"{ev}:heuristic", "--trials", "12"]) == 2
    assert "the heuristic planner has no score" in capsys.readouterr().err
    assert script(ConfidenceConfig, run, [f"{ev}:hpg", "--trials", "12"]) == 2  # the untrained actor never grasps
    err = capsys.readouterr().err
    assert "0 successes" in err and err.count("\n") == 1

    result, score, ok, _ = graded_by_the_actor(ev, tmp_path / "scored", untrained_hpg, 12, capsys)
    assert result["attempts"] == 12 and result["successes"] == ok.sum() and 0 < ok.sum() < 12
    assert result["auc"] == pytest.approx(pairwise(score[ok], score[~ok]), abs=1e-6)
    assert result["median_success"] == pytest.approx(np.median(score[ok]), rel=1e-5)
    assert "first_attempt_auc" not in result  # single objects: every grasp is a first attempt
    assert (tmp_path / "scored" / "confidence-heuristic.png").stat().st_size > 0


@pytest.mark.slow
def test_confidence_on_clutter_rounds_splits_first_attempts_from_later_ones(tmp_path, untrained_hpg, capsys):
    """On clutter rounds the AUC is also reported on each round's first attempts and on its later ones, each
    the pairwise count over that subset."""
    sim = SimConfig(scene=SceneConfig(image_size=48, layout="pile", num_objects=3))
    ev = tmp_path / "ev"
    evaluate(EvaluateConfig(policy=("heuristic",), trials=(8,), seeds=1, out=ev, progress=False, sim=sim))
    result, score, ok, step = graded_by_the_actor(ev, tmp_path / "scored", untrained_hpg, 8, capsys)
    first = step == 0
    assert first.sum() == 8 and (~first).sum() > 0 and result["attempts"] == len(step)
    for subset, key in ((first, "first_attempt_auc"), (~first, "later_attempts_auc")):
        assert 0 < ok[subset].sum() < subset.sum()  # the seeds give both outcomes in each subset
        assert result[key] == pytest.approx(pairwise(score[subset & ok], score[subset & ~ok]), abs=1e-6)


def pairwise(successes: np.ndarray, failures: np.ndarray) -> float:
    """The AUC by brute force: the share of (success, failure) pairs the success scored above, ties one half."""
    return float(np.mean([(a > b) + 0.5 * (a == b) for a in successes for b in failures]))


def graded_by_the_actor(ev, scored, actor, trials: int, capsys):
    """`evaluate confidence` on the heuristic's logs of ``ev`` named as graded by ``actor``; its JSON result, and
    each grasp's pi(p|s) computed independently from the logged depth, its success and its attempt number."""
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.policies.hpg import load_actor
    from hybridgrasp.policies.nets import preprocess

    shutil.copytree(ev / "logs", scored / "logs", ignore=shutil.ignore_patterns("hpg-*"))
    (scored / "evaluate_config.json").write_text(json.dumps({"policy": [f"heuristic:hpg={actor}"]}))
    assert script(ConfidenceConfig, run, [str(scored), "--trials", str(trials), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    model, _ = load_actor(actor)
    score, ok, step = [], [], []
    for episode in read_episodes(sorted((scored / "logs").glob("*.mcap"))):
        for s in episode.steps:
            with torch.no_grad():
                logits, _ = model(preprocess(s.depth))
            score.append(torch.softmax(logits[0], -1)[s.grasp.index(s.depth.shape[1])].item())
            ok.append(s.success)
            step.append(s.step)
    return result, np.array(score), np.array(ok), np.array(step)
