"""The hybrid actor-critic: the critic's target, the actor's step, the target network, resume, the CLI."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from hybridgrasp.policies.hac import HybridCritic, angle_code
from hybridgrasp.policies.hpg import wrap
from hybridgrasp.policies.nets import preprocess
from hybridgrasp.sim import SceneConfig, SimConfig
from hybridgrasp.train.hac import (
    Replay,
    TrainHACConfig,
    actor_objective,
    angle_target_loss,
    critic_targets,
    hac_step,
    random_pixel_loss,
    random_pixels,
    train_hac,
)

TINY = SimConfig(scene=SceneConfig(image_size=32))


def two_step_replay() -> Replay:
    """A round of two attempts (a failure, then a success that ends it) and a lone single-object success."""
    rng = np.random.default_rng(0)
    replay = Replay()
    replay.add(rng.random((3, 32, 32), dtype=np.float32) * 0.05 + 0.55, [40, 300, 500], [0.1, -0.4, 1.0],
               [0.0, 1.0, 1.0], [("a", 1), ("a", 1), ("b", 1)], [0, 1, 0])
    return replay


def test_the_critics_target_on_a_hand_built_two_step_transition():
    replay = two_step_replay()
    assert replay.next.tolist() == [1, -1, -1]  # the failure's next attempt is row 1; the others end a round
    torch.manual_seed(0)
    model, target = HybridCritic(q_max=10.0), HybridCritic(q_max=10.0)
    y = critic_targets(model, target, replay, np.array([0, 1, 2]), gamma=0.9)
    with torch.no_grad():  # the max over the target's own feature grid, by hand, pixel by pixel
        features = target.features(preprocess(replay.depth[1]))[0]
        c, h, w = features.shape
        best = max(target.q_max * torch.sigmoid(target.critic(torch.cat([f, angle_code(target.angle_of(f))])))[0]
                   for f in (features[:, i, j] for i in range(h) for j in range(w)))
    assert float(y[0]) == pytest.approx(0.0 + 0.9 * float(best), rel=1e-5)
    assert y[1:].tolist() == [1.0, 1.0]
    # the target network gives it, not the network being trained
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    assert torch.equal(critic_targets(model, target, replay, np.array([0, 1, 2]), 0.9), y)


def test_the_replay_grows_in_place_and_holds_what_was_added_in_order():
    """Online iterations add a few rows at a time: the replay keeps them as one concatenation would, links each
    round's attempts within an add, and reallocates far less often than once per add."""
    rng = np.random.default_rng(1)
    replay, added, buffers = Replay(), [], []
    for i, n in enumerate([40] + [3] * 12):
        rows = (rng.random((n, 8, 8), dtype=np.float32), rng.integers(0, 64, n), rng.random(n, dtype=np.float32),
                (rng.random(n) < 0.5).astype(np.float32))
        replay.add(*rows, [(f"it{i}", 0)] * n, range(n))
        added.append(rows)
        buffers.append(replay._store["depth"])  # held, so that no id is reused
    for got, parts in zip((replay.depth, replay.pixel, replay.angle, replay.reward), zip(*added, strict=True),
                          strict=True):
        np.testing.assert_array_equal(got, np.concatenate(parts))
    assert len(replay) == 76 and len({id(b) for b in buffers}) <= 4  # room for 40 -> 50 -> 61 -> 76 rows over 13 adds
    assert replay.next[:40].tolist() == [*range(1, 40), -1] and replay.next[40:43].tolist() == [41, 42, -1]
    with pytest.raises(ValueError, match="depth images"):
        replay.add(np.zeros((1, 4, 4), np.float32), [0], [0.0], [1.0], [("x", 0)], [0])


def test_a_successes_only_replay_keeps_the_successes_of_every_add_as_last_steps():
    """--successes-only filters the online rounds as it does the logs: of each add only the rewarded rows, in
    order, none linked to a next attempt; an add of failures alone adds nothing."""
    rng = np.random.default_rng(2)
    replay, kept = Replay(successes_only=True), []
    for i, n in enumerate([20, 3, 3, 5]):
        reward = (rng.random(n) < 0.5).astype(np.float32) if i != 1 else np.zeros(n, np.float32)
        depth = rng.random((n, 8, 8), dtype=np.float32)
        replay.add(depth, rng.integers(0, 64, n), rng.random(n, dtype=np.float32), reward, [(f"it{i}", 0)] * n,
                   range(n))
        kept.append(depth[reward > 0])
    np.testing.assert_array_equal(replay.depth, np.concatenate(kept))
    assert len(replay) == sum(len(k) for k in kept) > 0 and (replay.reward > 0).all() and (replay.next == -1).all()


def test_the_actors_step_moves_the_angle_toward_a_higher_q_on_a_toy_critic():
    """A critic that reads only the angle, Q = sigmoid(cos 2(phi - 0.6)): the actor's gradient step turns x
    toward 0.6 at every pixel, and leaves the critic and the encoder alone."""
    torch.manual_seed(1)
    model = HybridCritic(q_max=1.0)
    with torch.no_grad():
        last = model.critic[-1]
        for layer in model.critic:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.zero_()
                layer.bias.zero_()
        first = model.critic[0]
        first.weight[0, 128], first.weight[0, 129] = math.cos(1.2), math.sin(1.2)  # relu(cos 2(phi - 0.6))
        first.weight[1, 128], first.weight[1, 129] = -math.cos(1.2), -math.sin(1.2)
        model.critic[2].weight[0, 0], model.critic[2].weight[1, 1] = 1.0, 1.0
        last.weight[0, 0], last.weight[0, 1] = 1.0, -1.0
    depth = torch.rand(2, 1, 32, 32) * 0.05
    points = model.at(model.features(depth), torch.tensor([100, 700]), (32, 32))
    before = model.angle_of(points).detach()
    critic = {k: v.clone() for k, v in model.critic.state_dict().items()}
    encoder = {k: v.clone() for k, v in model.encoder.state_dict().items()}
    sgd = torch.optim.SGD(model.parameters(), lr=0.5)
    for _ in range(30):
        sgd.zero_grad()
        (-actor_objective(model, points).mean()).backward()
        sgd.step()
    after = model.angle_of(points).detach()
    gap = lambda a: wrap(a - 0.6).abs()  # noqa: E731
    assert torch.all(gap(after) < gap(before)) and torch.all(gap(after) < 0.2)
    assert all(torch.equal(critic[k], v) for k, v in model.critic.state_dict().items())
    assert all(torch.equal(encoder[k], v) for k, v in model.encoder.state_dict().items())


def test_the_target_network_follows_by_polyak_averaging_only():
    replay = two_step_replay()
    torch.manual_seed(0)
    model, target = HybridCritic(q_max=10.0), HybridCritic(q_max=10.0)
    old = {k: v.clone() for k, v in target.state_dict().items()}
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    hac_step(model, target, optimizer, replay, np.array([0, 1, 2]), TrainHACConfig(batches=("x",), tau=0.25, sim=TINY))
    new = model.state_dict()
    for k, v in target.state_dict().items():
        assert torch.allclose(v, 0.75 * old[k] + 0.25 * new[k], atol=1e-6)


@pytest.mark.slow
def test_the_random_pixel_prior_by_hand_and_it_lowers_the_pixels_the_logs_never_tried():
    """--negatives: cross-entropy toward Q = 0 at random feature-grid pixels, by hand; steps that weigh it lower
    the critic on the pixels the logs never tried and keep the logged success high; the pixels are a function of
    the step alone."""
    replay = two_step_replay()
    idx = np.array([0, 1, 2])
    torch.manual_seed(0)
    model = HybridCritic(q_max=1.0)
    pixels = np.array([[0, 5], [63, 7], [12, 12]])
    with torch.no_grad():
        features = model.features(preprocess(replay.depth[idx]))
        f = features.reshape(3, 128, -1)
        z = torch.stack([model.critic(torch.cat([f[i, :, k], angle_code(model.angle_of(f[i, :, k]))]))[0]
                         for i in range(3) for k in pixels[i]])
        expected = torch.nn.functional.softplus(z).mean()  # -log(1 - sigmoid(z))
        assert float(random_pixel_loss(model, features, pixels)) == pytest.approx(float(expected), rel=1e-5)
    cfg = TrainHACConfig(batches=("x",), batch=3, negatives=1.0, angle_target=0.0, sim=TINY)
    assert np.array_equal(random_pixels(cfg, 4, replay, 3), random_pixels(cfg, 4, replay, 3))
    assert random_pixels(cfg, 4, replay, 3).max() < 64
    assert random_pixels(replace(cfg, negatives=0.0), 4, replay, 3) is None

    def after(weight: float) -> tuple[float, float]:
        run = replace(cfg, negatives=weight)
        torch.manual_seed(0)
        model, target = HybridCritic(q_max=1.0), HybridCritic(q_max=1.0)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
        for step in range(30):
            hac_step(model, target, optimizer, replay, idx, run, step)
        with torch.no_grad():
            features = model.features(preprocess(replay.depth[idx]))
            q, _ = model.grid(features)
            logged = model.at(features, torch.as_tensor(replay.pixel[idx]), (32, 32))
            success = model.q_max * torch.sigmoid(model.q_logit(logged, torch.as_tensor(replay.angle[idx])))[2]
            return float(q.median()), float(success)

    (grid_without, _), (grid_with, success_with) = after(0.0), after(1.0)
    assert grid_with < grid_without - 0.2 and success_with > 0.8


@pytest.mark.slow
def test_the_angle_target_by_hand_and_it_turns_the_actor_toward_the_successes_angles_alone():
    """--angle-target: 1 - cos 2(x - phi) over the logged successes, by hand (the failure's angle counts for
    nothing), its gradient reaching the encoder; steps that weigh it turn the actor's angle at the successes'
    pixels onto their logged angles."""
    replay = two_step_replay()  # rewards 0, 1, 1 at angles 0.1, -0.4, 1.0
    idx = np.array([0, 1, 2])
    angle, reward = torch.as_tensor(replay.angle[idx]), torch.as_tensor(replay.reward[idx])

    def logged_points(model):
        return model.at(model.features(preprocess(replay.depth[idx])), torch.as_tensor(replay.pixel[idx]), (32, 32))

    torch.manual_seed(0)
    model, target = HybridCritic(q_max=1.0), HybridCritic(q_max=1.0)
    with torch.no_grad():
        points = logged_points(model)
        x = model.angle_of(points)
        expected = np.mean([1 - math.cos(2 * (float(x[i]) - float(angle[i]))) for i in (1, 2)])
        assert float(angle_target_loss(model, points, angle, reward)) == pytest.approx(expected, rel=1e-5)
        assert float(angle_target_loss(model, points, angle, torch.zeros(3))) == 0.0
    angle_target_loss(model, logged_points(model), angle, reward).backward()  # it reaches the encoder, as H-PG's
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in model.encoder.parameters())
    model.zero_grad(set_to_none=True)
    gap = lambda a: wrap(a - angle).abs()  # noqa: E731
    before = gap(x)
    cfg = TrainHACConfig(batches=("x",), batch=3, negatives=0.0, angle_target=1.0, sim=TINY)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for step in range(60):
        hac_step(model, target, optimizer, replay, idx, cfg, step)
    with torch.no_grad():
        after = gap(model.angle_of(logged_points(model)))
    assert torch.all(after[1:] < 0.1) and torch.all(after[1:] < before[1:])


@pytest.fixture(scope="module")
def batches(tmp_path_factory):
    from hybridgrasp.collect.stage import CollectConfig, collect
    from hybridgrasp.datasets.pg import PGDatasetConfig, build_pg_dataset

    root = tmp_path_factory.mktemp("hac")
    collect(CollectConfig(out=root / "h.mcap", episodes=12, seed=5, progress=False, sim=TINY))
    build_pg_dataset(PGDatasetConfig(logs=(str(root / "h.mcap"),), out=root / "pg", progress=False))
    return root / "pg"


def tiny(out, batches, **kw):
    return TrainHACConfig(**{**dict(batches=(str(batches),), out=out, iterations=3, online_iterations=3,
                                    online_episodes=2, updates_per_iteration=2, batch=4, eval_every=3,
                                    eval_episodes=2, checkpoint_every=2, progress=False, sim=TINY), **kw})


def assert_same_run(a, b, iterations: int) -> None:
    """The two run directories hold the same weights and target network bit for bit, and the same losses."""
    for name in ("model.safetensors", "target.safetensors"):
        wa, wb = load_file(str(a / name)), load_file(str(b / name))
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wb)
    rows = [[json.loads(line)["loss"] for line in (r / "metrics.jsonl").read_text().splitlines()] for r in (a, b)]
    assert rows[0] == rows[1] and len(rows[0]) == iterations


@pytest.mark.slow
def test_resume_mid_online_phase_gives_the_weights_of_an_uninterrupted_run(batches, tmp_path):
    """Stopped after 4 of 6 iterations (one online iteration in), resumed: the same weights, target network and
    metrics as a run straight through; the online rounds come back from the run's own logs."""
    train_hac(tiny(tmp_path / "a", batches, stop_after=4))
    result = train_hac(tiny(tmp_path / "a", batches, resume=True))
    train_hac(tiny(tmp_path / "b", batches))
    assert_same_run(tmp_path / "a", tmp_path / "b", 6)
    assert result["replay_rows"] > 12  # the logged rows and the online rounds


@pytest.mark.slow
def test_train_hac_from_the_cli_then_evaluate_it_and_bad_checkpoints_are_one_line(batches, tmp_path, capsys):
    from hybridgrasp.cli import main

    run = tmp_path / "run"
    assert main(["train", "hac", "--batches", str(batches), "--iterations", "2", "--eval-every", "2",
                 "--eval-episodes", "2", "--batch", "4", "--sim.scene.image-size", "32", "--out", str(run),
                 "--no-progress", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["final_eval_success"] is not None and (run / "curve.png").is_file()
    assert json.loads((run / "train_config.json").read_text())["recipe"] == "offline"
    config = json.loads((run / "config.json").read_text())  # the target's weights beside leave it whole
    assert config["iteration"] == 2 and config["threads"] == torch.get_num_threads()
    assert json.loads((run / "objects.json").read_text()) == {"builtin": sorted(
        json.loads((batches / "dataset.json").read_text())["object_sets"]["builtin"])}
    assert main(["evaluate", "--policy", f"hac={run}", "--trials", "2", "--seeds", "1", "--sim.scene.image-size",
                 "32", "--allow-seen-objects", "--out", str(tmp_path / "ev"), "--no-progress"]) == 0
    capsys.readouterr()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.json").write_text(json.dumps({"architecture": "ggcnn"}))
    (run / "model.safetensors").write_bytes(b"not safetensors")
    for checkpoint, message in ((tmp_path / "bad", "holds a 'ggcnn' model"), (run, "not a readable safetensors")):
        assert main(["collect", "--policy", "hac", "--checkpoint", str(checkpoint), "--episodes", "1",
                     "--out", str(tmp_path / "c.mcap")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1


@pytest.mark.slow
def test_a_run_extended_to_more_steps_is_the_longer_run_and_one_gone_online_keeps_its_offline_length(batches,
                                                                                                    tmp_path):
    """Resumed with a larger --iterations (and an online phase) before any online iteration ran: the weights,
    target network and losses of the longer run straight through. Past its offline phase it refuses another
    --iterations, naming the setting, and a shorter online phase than it has run; a longer online phase is the
    longer run straight through too."""
    from hybridgrasp.errors import UserError

    train_hac(tiny(tmp_path / "a", batches, iterations=2, online_iterations=0))
    train_hac(tiny(tmp_path / "a", batches, iterations=3, online_iterations=1, resume=True))
    train_hac(tiny(tmp_path / "b", batches, iterations=3, online_iterations=1))
    assert_same_run(tmp_path / "a", tmp_path / "b", 4)
    with pytest.raises(UserError, match="--iterations 5: the run was started with 3"):
        train_hac(tiny(tmp_path / "a", batches, iterations=5, online_iterations=1, resume=True))
    with pytest.raises(UserError, match="--online-iterations 0: it has run 1 online iterations"):
        train_hac(tiny(tmp_path / "a", batches, iterations=3, online_iterations=0, resume=True))
    train_hac(tiny(tmp_path / "a", batches, iterations=3, online_iterations=3, resume=True))
    train_hac(tiny(tmp_path / "c", batches, iterations=3, online_iterations=3))
    assert_same_run(tmp_path / "a", tmp_path / "c", 6)


@pytest.mark.slow
def test_the_clutter_recipe_sets_the_defaults_options_override_them_and_a_run_records_it(tmp_path, capsys):
    """--recipe clutter: its settings are the defaults, an option beside it wins, the scene's sizes follow the
    layout given beside it; without a recipe the options' own defaults (offline); an unknown one is one line."""
    from hybridgrasp.cli import _config, _match, main
    from hybridgrasp.config import deferred_validation
    from hybridgrasp.train.hac import RECIPES

    argv = ["train", "hac", "--recipe", "clutter", "--batches", "x", "--sim.scene.layout", "pile",
            "--online-iterations", "5"]
    with deferred_validation():
        cfg = _config(_match(argv), argv[2:])
        plain = _config(_match(argv), ["--batches", "x"])
    assert cfg.recipe == "clutter" and cfg.online_iterations == 5
    for key, value in RECIPES["clutter"].settings:
        if key != "online_iterations":
            assert getattr(cfg, key) == value, key
    assert (cfg.sim.scene.num_objects, cfg.sim.scene.max_steps) == (5, 10)
    assert (plain.recipe, plain.iterations, plain.online_iterations) == ("offline", 2000, 0)
    assert main(["train", "hac", "--recipe", "chef", "--batches", "x", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "unknown recipe 'chef' (known: offline, clutter, or a FILE.json" in err and err.count("\n") == 1
    assert not (tmp_path / "a").exists()


@pytest.mark.slow
def test_a_run_that_acts_with_its_target_network_trains_the_same_and_its_planner_loads_the_target(batches,
                                                                                                  tmp_path):
    """--act-with target changes what acts greedily (the evaluations, the planner of the finished run), not what
    is learnt: the same weights and losses as acting online (the online rounds still act with the online
    network). The planner of the run loads target.safetensors; a finished online run resumed with
    --act-with target is rewritten to act so, its weights untouched."""
    from hybridgrasp.policies.hac import load_critic

    train_hac(tiny(tmp_path / "t", batches, act_with="target"))
    train_hac(tiny(tmp_path / "o", batches))
    assert_same_run(tmp_path / "t", tmp_path / "o", 6)
    target = load_file(str(tmp_path / "t" / "target.safetensors"))
    online = load_file(str(tmp_path / "t" / "model.safetensors"))
    assert any(not torch.equal(target[k], online[k]) for k in target)
    for run, weights in ((tmp_path / "t", target), (tmp_path / "o", online)):
        model, config = load_critic(run)
        assert all(torch.equal(model.state_dict()[k], weights[k]) for k in weights)
    before = {name: (tmp_path / "o" / name).read_bytes() for name in ("model.safetensors", "target.safetensors")}
    train_hac(tiny(tmp_path / "o", batches, act_with="target", resume=True))
    assert json.loads((tmp_path / "o" / "config.json").read_text())["act_with"] == "target"
    assert all((tmp_path / "o" / name).read_bytes() == data for name, data in before.items())
    model, _ = load_critic(tmp_path / "o")
    assert all(torch.equal(model.state_dict()[k], target[k]) for k in target)


@pytest.mark.slow
def test_a_successes_only_run_keeps_the_successes_of_its_online_rounds_too(batches, tmp_path):
    """--successes-only with an online phase: the replay ends holding the logged successes and those of the
    run's own rounds (read back from its rollout logs), none of their failures."""
    from hybridgrasp.datasets.pg import read_pg_rows
    from hybridgrasp.logs.reader import read_episodes

    result = train_hac(tiny(tmp_path / "s", batches, successes_only=True))
    logged = read_pg_rows(batches, ("reward",))["reward"]
    online = [s for seg in sorted((tmp_path / "s").glob("rollouts-*.mcap")) for e in read_episodes(seg)
              if e.planner == "hac" for s in e.steps]
    assert len(online) >= 3 * 2 and not all(s.success for s in online)  # 3 iterations of 2 rounds, failures among them
    assert result["replay_rows"] == int((logged > 0).sum()) + sum(s.success for s in online)
    assert int((logged > 0).sum()) < len(logged)  # the logs held failures to drop
