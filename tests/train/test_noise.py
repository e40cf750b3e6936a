"""train noise: the signal and noise of H-PG's online gradient, by hand and on a CI-sized run's own rounds."""

import dataclasses

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hybridgrasp.cli import main
from hybridgrasp.train.noise import NoiseConfig, measure, signal_and_noise
from hybridgrasp.train.recipes import TrainHPGConfig
from tests.train.test_pg import TINY


def test_signal_and_noise_by_hand():
    # four batch gradients: mean (1, 0), deviations 0, (0, 2), (0, -2), 0
    s = signal_and_noise(np.array([[1.0, 0], [1, 2], [1, -2], [1, 0]]))
    assert s["noise_trace"] == pytest.approx(8 / 3)  # sum of squared deviations over n - 1
    assert s["signal_squared"] == pytest.approx(1 - 8 / 3 / 4)  # ||mean||^2 less the noise's share of it
    assert s["batches_for_signal"] == pytest.approx(8)
    assert s["halves_cosine"] == pytest.approx(0)  # even batches' mean (1, -1), odd ones' (1, 1)
    same = signal_and_noise(np.ones((6, 3)))
    assert same["noise_trace"] == 0 and same["batches_for_signal"] == 0 and same["halves_cosine"] == pytest.approx(1)
    pure = signal_and_noise(np.array([[1.0, 0], [-1, 0], [0, 1], [0, -1]]))  # no mean at all
    assert pure["signal_squared"] < 0 and pure["batches_for_signal"] is None
    assert pure["halves_cosine"] == pytest.approx(-1)  # even batches' mean (0.5, 0.5), odd ones' the opposite


@pytest.mark.slow
def test_train_noise_reads_a_runs_online_rounds_and_takes_the_gradient_its_update_follows(tmp_path, monkeypatch,
                                                                                             capsys):
    """On a 4-iteration run (switch at 2), with each online grasp's reward set alternately to 1 and 0: the two
    online batches' gradients, as `train noise` measures them, are the steps a plain SGD update of lr 1 would
    take from the first phase (their cosine, which is the halves' cosine with two batches)."""
    from hybridgrasp.train import hpg
    from hybridgrasp.train.hpg import FROZEN, AngleTerm, freeze_encoder, pg_step

    real = hpg.Batch.of
    monkeypatch.setattr(hpg.Batch, "of", lambda episodes: dataclasses.replace(
        real(episodes), reward=(np.arange(sum(len(e.steps) for e in episodes)) % 2 == 0).astype(float)))
    cfg = TrainHPGConfig(out=tmp_path / "h", iterations=4, batch=2, explore_fraction=0.5, eval_every=2,
                         eval_episodes=2, checkpoint_every=1, progress=False, sim=TINY, switch_fraction=0.5)
    hpg.train_pg(cfg, "hpg")
    result = measure(NoiseConfig(tmp_path / "h"))
    assert result["switch"] == 2 and result["iterations"] == [2, 3] and result["attempts"] == 4
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.policies.hpg import load_actor

    rounds = [e for e in read_episodes(sorted((tmp_path / "h").glob("rollouts-*.mcap"))) if e.planner == "hpg"]

    def sgd_steps(baseline, critic=None):
        """The position head's SGD step of lr 1 from the first phase on each online batch."""
        steps = []
        for it in (2, 3):
            model, _ = load_actor(tmp_path / "h" / "first-phase")
            freeze_encoder(model)
            before = {k: v.clone() for k, v in model.state_dict().items()}
            heads = [p for p in model.parameters() if p.requires_grad]
            pg_step(model, torch.optim.SGD(heads, lr=1.0), hpg.Batch.of([e for e in rounds if e.iteration == it]),
                    FROZEN, cfg.sigma_end, AngleTerm(), cfg.gamma, baseline, critic)
            position = [k for k in model.state_dict() if k.startswith("position_head")]
            steps.append(torch.cat([(before[k] - model.state_dict()[k]).reshape(-1) for k in position]).numpy())
        return steps, position

    def cosine(a, b):
        return a @ b / np.linalg.norm(a) / np.linalg.norm(b)

    steps, position = sgd_steps("batch")
    eq7 = result["variants"][0]
    assert eq7["baseline"] == "batch" and eq7["position_head"]["halves_cosine"] == pytest.approx(cosine(*steps),
                                                                                                 abs=1e-4)
    assert eq7["position_head"]["batches"] == 2
    # --critic: a fourth advantage, the TD errors `train hpg --baseline critic` steps on
    from hybridgrasp.train.hpg import CriticCredit
    from tests.train.test_pg import saved_critic

    critic = saved_critic(tmp_path / "c")
    with_critic = measure(NoiseConfig(tmp_path / "h", critic=critic))
    row = with_critic["variants"][-1]
    assert [r["key"] for r in with_critic["variants"]] == ["batch", "step", "immediate", "critic"]
    assert row["gamma"] == 0.5 and row["position_head"]["halves_cosine"] == pytest.approx(
        cosine(*sgd_steps("critic", CriticCredit(critic))[0]), abs=1e-4)
    assert main(["train", "noise", str(tmp_path / "h")]) == 0
    assert "batches for signal = noise" in capsys.readouterr().out
    # --step-out: the first phase with its position head moved down the mean gradient to a KL of 0.01
    stepped = measure(NoiseConfig(tmp_path / "h", step_out=tmp_path / "s", step_advantage=("batch", "random"),
                                  step_kl=(0.01,)))
    step, control = stepped["steps"]
    assert control["reached_kl"] == pytest.approx(0.01, rel=1e-3)  # the control: a random direction, as far
    control_delta = torch.cat([(load_file(str(tmp_path / "s" / "random-kl0.01" / "model.safetensors"))[k]
                                - load_file(str(tmp_path / "h" / "first-phase" / "model.safetensors"))[k]).reshape(-1)
                               for k in position]).numpy()
    assert step["out"] == str(tmp_path / "s" / "batch-kl0.01") and step["reached_kl"] == pytest.approx(0.01, rel=1e-3)
    first = load_file(str(tmp_path / "h" / "first-phase" / "model.safetensors"))
    moved = load_file(str(tmp_path / "s" / "batch-kl0.01" / "model.safetensors"))
    assert all(torch.equal(first[k], moved[k]) for k in first if not k.startswith("position_head"))
    delta = torch.cat([(moved[k] - first[k]).reshape(-1) for k in position]).numpy()  # in the order of steps
    mean_gradient = (steps[0] + steps[1]) / 2  # an SGD step of lr 1 is the gradient; the move goes down it
    assert delta @ mean_gradient / np.linalg.norm(mean_gradient) / np.linalg.norm(delta) == pytest.approx(-1, abs=1e-4)
    assert abs(control_delta @ delta) / np.linalg.norm(control_delta) / np.linalg.norm(delta) < 0.5
    norm = np.linalg.norm(torch.cat([first[k].reshape(-1) for k in position]).numpy())
    assert step["moved"] == pytest.approx(np.linalg.norm(delta) / norm, rel=1e-4)
    assert step["states"] == 4 and 0 <= step["argmax_changed"] <= 1 and step["entropy_before"] != step["entropy_after"]
    assert load_actor(tmp_path / "s" / "batch-kl0.01")[1]["noise_step"]["advantage"] == "batch"
    kept = tmp_path / "s" / "batch-kl0.01" / "objects.json"
    assert kept.read_text() == (tmp_path / "h" / "objects.json").read_text()


def test_train_noise_refuses_what_is_not_a_run_past_its_switch(tmp_path, capsys):
    assert main(["train", "noise", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothing" in err and "Traceback" not in err and len(err.splitlines()) == 1
