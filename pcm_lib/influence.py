"""Influence tensors I^p and I^m (Appendix 'ToM-related factors').

I_{s,a,b} in [0, 1] is the influence subject s believes agent b has on agent a
(a may be s itself); every row sums to 1 over b.  The paper's tables give rows
up to a factor ('~', e.g. I^m_{11.} ~ [1, 12.5]); ``normalise_rows`` turns them
into the tensor the equations use.
"""

from __future__ import annotations

import numpy as np


def normalise_rows(tensor: np.ndarray) -> np.ndarray:
    """Scale each row I_{s,a,.} to sum to 1; rows must be non-negative, not all 0.

    Parameters
    ----------
    tensor : array_like, shape (..., n_agents)
        Influence weights up to a factor per row, as the tables give them
        ('~', e.g. I^m_{11.} ~ [1, 12.5]); usually (n_agents, n_agents, n_agents).

    Returns
    -------
    ndarray, the shape of ``tensor``
        The rows scaled to sum to 1 over the last axis.

    Raises
    ------
    ValueError
        If a weight is negative or a row has no positive weight.

    Notes
    -----
    Appendix B.2 'ToM-related factors': I^p and I^m are collections
    (I_{sab} in [0, 1]) with sum_b I_{sab} = 1 for every s, a.
    """
    t = np.asarray(tensor, dtype=float)
    if (t < 0).any():
        raise ValueError("influence weights must be >= 0")
    sums = t.sum(axis=-1, keepdims=True)
    if (sums <= 0).any():
        raise ValueError("every influence row needs a positive weight")
    return t / sums


def self_only(n_agents: int) -> np.ndarray:
    """I_{s,a,b} = 1 if a == b else 0: no agent is influenced by another.

    Parameters
    ----------
    n_agents : int
        The number of agents.

    Returns
    -------
    ndarray, shape (n_agents, n_agents, n_agents)
        The influence tensor of Appendix B.2 'ToM-related factors' with every row
        a one-hot at its own agent, as Tables 3-6 write 'none'.
    """
    eye = np.eye(n_agents)
    return np.broadcast_to(eye, (n_agents, n_agents, n_agents)).copy()
