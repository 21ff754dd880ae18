"""Influence tensors I^p and I^m (Appendix 'ToM-related factors').

I_{s,a,b} in [0, 1] is the influence subject s believes agent b has on agent a
(a may be s itself); every row sums to 1 over b.  The paper's tables give rows
up to a factor ('~', e.g. I^m_{11.} ~ [1, 12.5]); ``normalise_rows`` turns them
into the tensor the equations use.
"""

from __future__ import annotations

import numpy as np


def normalise_rows(tensor: np.ndarray) -> np.ndarray:
    """Scale each row I_{s,a,.} to sum to 1; rows must be non-negative, not all 0."""
    t = np.asarray(tensor, dtype=float)
    if (t < 0).any():
        raise ValueError("influence weights must be >= 0")
    sums = t.sum(axis=-1, keepdims=True)
    if (sums <= 0).any():
        raise ValueError("every influence row needs a positive weight")
    return t / sums


def self_only(n_agents: int) -> np.ndarray:
    """I_{s,a,b} = 1 if a == b else 0: no agent is influenced by another."""
    eye = np.eye(n_agents)
    return np.broadcast_to(eye, (n_agents, n_agents, n_agents)).copy()
