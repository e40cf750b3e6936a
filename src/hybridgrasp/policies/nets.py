"""What the learned planners share: the network input and loading a network from a run directory."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hybridgrasp.errors import UserError
from hybridgrasp.policies.checkpoint import WEIGHTS, load_weights, read_config


def preprocess(depth: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Depth (..., H, W) metres -> zero-mean network input (N, 1, H, W), each image centred on its mean."""
    x = torch.as_tensor(np.asarray(depth, dtype=np.float32))
    if x.dim() == 2:
        x = x[None]
    x = x[:, None]
    return x - x.mean(dim=(-1, -2), keepdim=True)


def load_model(run: Path, architecture: str, build: Callable[[dict], nn.Module],
               weights: Callable[[dict], str] = lambda config: WEIGHTS) -> tuple[nn.Module, dict]:
    """The network of a run directory, built by ``build(config)`` and loaded from the weights file
    ``weights(config)`` names, in eval mode."""
    config = read_config(run)
    if config.get("architecture") != architecture:
        raise UserError(f"checkpoint {run} holds a {config.get('architecture')!r} model, not {architecture!r}")
    model = build(config)
    load_weights(run, model, weights(config))
    return model.eval(), config
