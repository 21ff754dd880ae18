"""Inference of others' preferences and the own-preference update.

Appendix 'Inverse inference on preferences': a subject s reads another agent
a's expressed valence v_a as evidence about what a feels for the entity it is
oriented to, weighted by how certain s is of a (sigma_{s,a}) and of a's view of
e (sigma_{a,e}); then s's own preferences move towards those it attributes to
others, by its preference-influence row I^p_{s,s,.}.
"""

from __future__ import annotations

import numpy as np


def gain(v: np.ndarray, q: np.ndarray, q_n: float, alpha: float, lam: float, power: float) -> np.ndarray:
    """g(v, q) = -q_n + (q_n - q) alpha + 1 / (1 + exp(-lambda f(v))), f(x) = x^power."""
    v = np.asarray(v, dtype=float)
    f = np.sign(v) * np.power(np.abs(v), power)
    return -q_n + (q_n - q) * alpha + 1.0 / (1.0 + np.exp(-lam * f))


def certainty(sigma_sa: np.ndarray, sigma_ae: np.ndarray) -> np.ndarray:
    """c_{s,a,e} = (1 - sigma_{s,a}) (1 - sigma_{a,e})."""
    return (1.0 - np.asarray(sigma_sa)) * (1.0 - np.asarray(sigma_ae))


def update_attributed(p_sae: np.ndarray, v_a: np.ndarray, c_sae: np.ndarray, q_n: float, alpha: float,
                      lam: float, power: float) -> np.ndarray:
    """p^{t+1}_{s,a,e} = p^t_{s,a,e} + g(v^t_a, p^t_{s,a,e}) c_{s,a,e}, kept in [0, 1]."""
    return np.clip(p_sae + gain(v_a, p_sae, q_n, alpha, lam, power) * c_sae, 0.0, 1.0)


def update_own(p_s: np.ndarray, ip_row: np.ndarray, subject: int) -> np.ndarray:
    """q^{t+1}_{s,e} = I^p_{s,s,s} q^t_{s,e} + sum_{a != s} I^p_{s,s,a} p^t_{s,a,e}.

    ``p_s`` is the subject's preference matrix p_{s,a,e} (agents x entities),
    ``ip_row`` its normalised row I^p_{s,s,.}.  Since the row sums to 1 this is
    ip_row @ p_s.  Returns the new q_s; the entry for the subject itself (its
    self-image, unused by any cost) is left as it was.
    """
    q_new = np.asarray(ip_row, dtype=float) @ np.asarray(p_s, dtype=float)
    q_new[subject] = p_s[subject, subject]
    return q_new
