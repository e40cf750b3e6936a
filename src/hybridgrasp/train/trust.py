"""One trust-region step of H-PG's position head on a whole online phase's rounds.

After the switch, H-PG's recipe steps the heads once per online batch, and each batch's gradient is mostly noise
(experiments/online-gradient-noise). The ``trust_kl`` K setting instead holds the first phase's heads while the
online iterations collect their rounds, then, at the last iteration, moves the position head once along the
mean gradient of Eq. 5 over all of those batches, as far as a mean KL divergence of K nats between its position
map before and after, over up to ``STATES`` of the online states. That experiment's ``--step-out`` takes the same
step from a run's kept first phase, to measure what a noiseless online phase would do. Only the position head moves:
the angle head's mean gradient is mostly its last bias (a turn of every jaw angle at once).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from hybridgrasp.policies.nets import preprocess

STATES = 512
"""How many online states (evenly spaced over the phase's attempts) the step's KL is measured on."""
HEAD = "position_head"


def head_parameters(model, head: str = HEAD) -> list[torch.nn.Parameter]:
    return [p for name, p in model.named_parameters() if name.startswith(head)]


@contextmanager
def head_kept(model, head: str = HEAD) -> Iterator[None]:
    """The head's weights put back as they were when the block ends (a step taken inside it, to be written
    out, leaves the model as it was)."""
    params = head_parameters(model, head)
    kept = [p.detach().clone() for p in params]
    try:
        yield
    finally:
        with torch.no_grad():
            for p, k in zip(params, kept, strict=True):
                p.copy_(k)


def logged_batches(out: Path, planner: str, first: int, stop: int | None = None) -> list[tuple[int, object]]:
    """The training batches a run logged as ``planner`` for iterations ``first`` up to ``stop`` (all after
    ``first`` where None), iteration by iteration, read from the segments that can hold them."""
    from hybridgrasp.logs.reader import read_episodes
    from hybridgrasp.train.objective import Batch
    from hybridgrasp.train.run import segments_from

    by_iteration: dict[int, list] = {}
    for episode in read_episodes(segments_from(out, first, stop)):
        it = episode.iteration
        if episode.planner == planner and it is not None and it >= first and (stop is None or it < stop):
            by_iteration.setdefault(it, []).append(episode)
    return [(it, Batch.of(by_iteration[it])) for it in sorted(by_iteration)]


def batch_gradients(model, batch, advantages: dict[str, np.ndarray], sigma: float, angle,
                    heads: tuple[str, ...] = (HEAD,)) -> dict[tuple[str, str], np.ndarray]:
    """The gradient of Eq. 5's loss over one batch for each named advantage, per head, flattened; the encoder's
    features computed once (it is frozen)."""
    from hybridgrasp.train.objective import policy_loss

    params = {head: head_parameters(model, head) for head in heads}
    with torch.no_grad():
        features = model.features(preprocess(batch.depth))
    out = {}
    for key, adv in advantages.items():
        model.zero_grad(set_to_none=True)
        loss, _ = policy_loss(model, batch, adv, sigma, angle, features)
        if loss is not None:
            loss.backward()
        for head in heads:
            out[key, head] = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                                        for p in params[head]]).numpy().copy()
    model.zero_grad(set_to_none=True)
    return out


def kl_states(depths: list[np.ndarray]) -> np.ndarray:
    """Up to STATES of the attempts' depth images, evenly spaced over them in order."""
    depth = np.concatenate(depths)
    return depth[np.unique(np.linspace(0, len(depth) - 1, min(STATES, len(depth))).round().astype(int))]


def position_maps(model, features: torch.Tensor, size) -> torch.Tensor:
    """log pi(p|s) of every pixel of each state, from the encoder's features."""
    with torch.inference_mode():
        return torch.log_softmax(model.heads(features, size)[0], -1)


def kl_step(model, states: np.ndarray, gradient: np.ndarray, kl: float) -> dict:
    """Move the position head down ``gradient`` (a mean loss gradient, flattened as ``batch_gradients``) until
    its map is ``kl`` nats from where it was, on average over ``states`` (bisection to 30 halvings); the model
    is left there. Returns how far it went."""
    params = head_parameters(model)
    base = [p.detach().clone() for p in params]
    direction = -torch.as_tensor(gradient, dtype=torch.float32)
    if not float(direction.norm()) > 0:  # no grasp's advantage differed from its baseline: nowhere to go
        return {"reached_kl": 0.0, "moved": 0.0, "states": len(states), "argmax_changed": 0.0,
                "entropy_before": None, "entropy_after": None}
    direction /= direction.norm()
    size = states.shape[1:]
    with torch.inference_mode():
        features = model.features(preprocess(states))
    before = position_maps(model, features, size)

    def place(eta: float) -> torch.Tensor:
        """Move the head eta along the direction from where it started; its maps there."""
        offset = 0
        with torch.no_grad():
            for p, b in zip(params, base, strict=True):
                p.copy_(b + eta * direction[offset:offset + p.numel()].reshape(p.shape))
                offset += p.numel()
        return position_maps(model, features, size)

    def distance(after: torch.Tensor) -> float:
        return float((before.exp() * (before - after)).sum(-1).mean())

    low, high = 0.0, 1e-3
    while distance(place(high)) < kl and high < 1e6:
        low, high = high, high * 2
    for _ in range(30):
        mid = (low + high) / 2
        low, high = (mid, high) if distance(place(mid)) < kl else (low, mid)
    after = place(high)
    entropy = [float(-(m.exp() * m).sum(-1).mean()) for m in (before, after)]
    return {"reached_kl": distance(after), "moved": high / float(torch.cat([b.reshape(-1) for b in base]).norm()),
            "states": len(states), "argmax_changed": float((before.argmax(-1) != after.argmax(-1)).float().mean()),
            "entropy_before": entropy[0], "entropy_after": entropy[1]}
