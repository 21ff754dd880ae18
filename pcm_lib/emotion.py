"""Emotion expression (Appendix 'Action 1: Emotion expression').

A subject expresses what it appraises: the relative perceived values
mu' = (mu - q_n) / (1 - q_n) of the entities it sees are summarised by l^n means
over the positive and the negative ones, and the valence is their difference.
"""

from __future__ import annotations

import numpy as np


def relative_value(mu: np.ndarray, q_n: float) -> np.ndarray:
    """mu'_s(e) = (mu_s(e) - q_n) / (1 - q_n)."""
    return (np.asarray(mu, dtype=float) - q_n) / (1.0 - q_n)


def _ln_mean(values: np.ndarray, mask: np.ndarray, n: float) -> np.ndarray:
    count = mask.sum(axis=-1)
    total = np.where(mask, np.power(np.abs(values), n), 0.0).sum(axis=-1)
    return np.where(count > 0, np.power(total / np.maximum(count, 1), 1.0 / n), 0.0)


def emotions(mu: np.ndarray, q_n: float, n: float) -> tuple[np.ndarray, np.ndarray]:
    """(e+, e-) over the last axis (the entities other than the subject).

    e+ = (mean over M+ of nu^n)^(1/n), M+ = {mu' >= 0}; e- likewise over
    M- = {mu' <= 0} with |nu|.  The paper writes the sum of (nu^n)^(1/n) over
    |M|^(1/n); its own choice of n (alpha^(1/n) = d) assumes this l^n mean,
    which we take (docs/model.md).  An empty set gives 0 (Table 2: e^0 = 0).
    """
    nu = relative_value(mu, q_n)
    return _ln_mean(nu, nu >= 0.0, n), _ln_mean(nu, nu <= 0.0, n)


def valence(mu: np.ndarray, q_n: float, n: float) -> np.ndarray:
    """v_s = e+ - e- (Appendix 'Action 1')."""
    e_pos, e_neg = emotions(mu, q_n, n)
    return e_pos - e_neg


def exponent_for(alpha: float, d: float) -> float:
    """n = ln(alpha) / ln(d): the exponent giving e+ = d when a fraction alpha is liked.

    The paper takes alpha = 1/2, d = 0.9, which gives 6.58, rounded to 7.
    """
    return float(np.log(alpha) / np.log(d))
