"""Pure return and advantage arithmetic of the paper's policy gradient (Eqs. 6 and 7)."""

from __future__ import annotations

import numpy as np


def reward_to_go(rewards: np.ndarray | list[float]) -> np.ndarray:
    """Eq. 6: A(s_t, a_t) = sum_{t' >= t} r_t' within one episode."""
    r = np.asarray(rewards, dtype=np.float64)
    return np.cumsum(r[::-1])[::-1].copy()


def centred(advantages: np.ndarray | list[float]) -> np.ndarray:
    """Eq. 7: A(tau) = r(tau) - mean over the batch of r(tau) (the paper's "standardised" advantage)."""
    a = np.asarray(advantages, dtype=np.float64)
    return a - a.mean() if a.size else a
