"""train noise: the signal and noise of H-PG's online gradient, by hand and on a CI-sized run's own rounds."""

import dataclasses

import numpy as np
import pytest
import torch
from noise import (
    CriticCredit,
    NoiseConfig,
    measure,
    next_in_episode,
    run,
    signal_and_noise,
    td_advantages,
)
from safetensors.torch import load_file

from hybridgrasp.cli import script
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.train.objective import Batch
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


def saved_critic(run, q_max: float = 2.0):
    """An untrained `train hac` network saved as a run directory (its values are what CriticCredit reads)."""
    from hybridgrasp.policies.checkpoint import save_weights
    from hybridgrasp.policies.hac import ARCHITECTURE, HybridCritic

    torch.manual_seed(3)
    model = HybridCritic(q_max=q_max)
    save_weights(run, model.state_dict(), {"architecture": ARCHITECTURE, "hidden": 64, "upsample": "resize",
                                           "q_max": q_max})
    return run


def test_td_advantages_by_hand():
    """The critic's credit: a round of 3 attempts (fail, success, success) and a single grasp, V = 0.8, 1.0, 0.4,
    0.6, gamma 0.5: r + 0.5 V(next) - V, no next value at a round's end, centred on the batch mean."""
    episode = np.array([4, 4, 4, 9])
    assert next_in_episode(episode).tolist() == [1, 2, -1, -1]
    delta = [0 + 0.5 * 1.0 - 0.8, 1 + 0.5 * 0.4 - 1.0, 1 - 0.4, 1 - 0.6]  # -0.3, 0.2, 0.6, 0.4: mean 0.225
    got = td_advantages(np.array([0.0, 1, 1, 1]), episode, np.array([0.8, 1.0, 0.4, 0.6]), 0.5)
    assert got.tolist() == pytest.approx([d - 0.225 for d in delta])
    assert next_in_episode(np.array([2, 2, 5, 5, 5])).tolist() == [1, -1, 3, 4, -1]


def test_the_critic_credit_reads_its_runs_greedy_value_and_discount(tmp_path):
    """CriticCredit: V(s) = max_p Q(s, p, x_p(s)) of the `train hac` network over its feature grid, gamma
    1 - 1 / Q_max, and a batch's advantages its TD errors under them."""
    from hybridgrasp.policies.hac import load_critic

    credit = CriticCredit(saved_critic(tmp_path / "c", q_max=2.0))
    assert credit.gamma == 0.5
    depth = np.random.default_rng(0).uniform(0.5, 0.6, (3, 32, 32)).astype(np.float32)
    model, _ = load_critic(tmp_path / "c")
    with torch.no_grad():
        q, _ = model.grid(model.features(preprocess(depth)))
    value = credit.values(depth)
    assert value == pytest.approx(q.max(-1).values.double().numpy()) and np.ptp(value) > 0
    batch = Batch(depth, np.zeros(3, int), np.zeros(3), np.array([0.0, 1, 1]), np.array([0, 0, 1]))
    assert credit.advantages(batch).tolist() == pytest.approx(
        td_advantages(batch.reward, batch.episode, value, 0.5).tolist())
    assert CriticCredit(saved_critic(tmp_path / "single", q_max=1.0)).gamma == 0.0  # a critic of single grasps


@pytest.mark.slow
def test_train_noise_reads_a_runs_online_rounds_and_takes_the_gradient_its_update_follows(tmp_path, monkeypatch,
                                                                                             capsys):
    """On a 4-iteration run (switch at 2), with each online grasp's reward set alternately to 1 and 0: the two
    online batches' gradients, as `train noise` measures them, are the steps a plain SGD update of lr 1 would
    take from the first phase (their cosine, which is the halves' cosine with two batches)."""
    from hybridgrasp.train import hpg
    from hybridgrasp.train.hpg import freeze_encoder
    from hybridgrasp.train.objective import AngleTerm, pg_step, policy_loss
    from hybridgrasp.train.schedule import FROZEN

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

    def sgd_steps(credit=None):
        """The position head's SGD step of lr 1 from the first phase on each online batch: pg_step's with Eq. 7's
        batch mean, or on Eq. 5's loss under ``credit(batch)``'s advantages."""
        steps = []
        for it in (2, 3):
            model, _ = load_actor(tmp_path / "h" / "first-phase")
            freeze_encoder(model)
            before = {k: v.clone() for k, v in model.state_dict().items()}
            heads = [p for p in model.parameters() if p.requires_grad]
            optimizer, batch = torch.optim.SGD(heads, lr=1.0), hpg.Batch.of([e for e in rounds if e.iteration == it])
            if credit is None:
                pg_step(model, optimizer, batch, FROZEN, cfg.sigma_end, AngleTerm(), cfg.gamma, "batch")
            else:
                policy_loss(model, batch, credit(batch), cfg.sigma_end, AngleTerm())[0].backward()
                optimizer.step()
            position = [k for k in model.state_dict() if k.startswith("position_head")]
            steps.append(torch.cat([(before[k] - model.state_dict()[k]).reshape(-1) for k in position]).numpy())
        return steps, position

    def cosine(a, b):
        return a @ b / np.linalg.norm(a) / np.linalg.norm(b)

    steps, position = sgd_steps()
    eq7 = result["variants"][0]
    assert eq7["baseline"] == "batch" and eq7["position_head"]["halves_cosine"] == pytest.approx(cosine(*steps),
                                                                                                 abs=1e-4)
    assert eq7["position_head"]["batches"] == 2
    # --critic: a fourth advantage, each grasp's TD error under a `train hac` critic
    critic = saved_critic(tmp_path / "c")
    with_critic = measure(NoiseConfig(tmp_path / "h", critic=critic))
    row = with_critic["variants"][-1]
    assert [r["key"] for r in with_critic["variants"]] == ["batch", "step", "immediate", "critic"]
    assert row["gamma"] == 0.5 and row["position_head"]["halves_cosine"] == pytest.approx(
        cosine(*sgd_steps(CriticCredit(critic).advantages)[0]), abs=1e-4)
    assert script(NoiseConfig, run, [str(tmp_path / "h")]) == 0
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
    assert script(NoiseConfig, run, [str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nothing" in err and "Traceback" not in err and len(err.splitlines()) == 1
    with pytest.raises(ValueError, match="step_advantage"):  # the critic's step needs --critic
        NoiseConfig(tmp_path, step_advantage=("critic",))


def test_a_missing_critic_is_one_line(tmp_path, capsys):
    assert script(NoiseConfig, run, [str(tmp_path), "--critic", str(tmp_path / "no-such-run")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no-such-run" in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_only_the_segments_that_can_hold_the_online_iterations_are_read(tmp_path):
    """A segment holds the iterations from its first to the next segment's: after a switch at 15, the segment
    from 10 still holds 15-19, the one from 0 cannot."""
    from hybridgrasp.train.run import segments, segments_from

    for first in (20, 0, 10):
        (tmp_path / f"rollouts-{first:05d}.mcap").touch()
    assert [first for first, _ in segments(tmp_path)] == [0, 10, 20]
    names = lambda it: [p.name for p in segments_from(tmp_path, it)]  # noqa: E731
    assert names(15) == names(10) == ["rollouts-00010.mcap", "rollouts-00020.mcap"]
    assert names(9) == ["rollouts-00000.mcap", "rollouts-00010.mcap", "rollouts-00020.mcap"]
    assert names(99) == ["rollouts-00020.mcap"]
    assert [p.name for p in segments_from(tmp_path, 15, stop=20)] == ["rollouts-00010.mcap"]  # 20's not begun


def test_a_step_taken_inside_head_kept_is_undone_on_leaving_even_by_an_error():
    from hybridgrasp.policies.hpg import HybridActor
    from hybridgrasp.train.trust import head_kept, head_parameters

    model = HybridActor()
    before = {k: v.clone() for k, v in model.state_dict().items()}

    def step():
        with torch.no_grad():
            for p in head_parameters(model):
                p.add_(1.0)
        assert not all(torch.equal(before[k], v) for k, v in model.state_dict().items())

    with head_kept(model):
        step()
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    with pytest.raises(RuntimeError, match="mid-step"), head_kept(model):
        step()
        raise RuntimeError("mid-step")
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


@pytest.mark.slow
def test_its_step_out_is_the_one_step_online_phase_of_train_hpg(tmp_path):
    """``--trust-kl`` steps once along the mean gradient of the online batches; the script's ``--step-out`` from
    the kept first phase on the same rounds gives the same weights."""
    from hybridgrasp.train.hpg import train_pg
    from tests.train.test_pg import tiny, weights

    train_pg(tiny(tmp_path / "t", trust_kl=0.2, frozen_gamma=0.0, baseline="step", batch=4), "hpg")
    final = weights(tmp_path / "t")
    measure(NoiseConfig(tmp_path / "t", step_out=tmp_path / "steps", step_advantage=("immediate",), step_kl=(0.2,)))
    noiseless = weights(tmp_path / "steps" / "immediate-kl0.2")
    assert all(torch.allclose(noiseless[k], final[k], atol=1e-6) for k in final)
