"""Emotion expression (Appendix 'Action 1: Emotion expression').

A subject expresses what it appraises: the relative perceived values
mu' = (mu - q_n) / (1 - q_n) of the entities it sees are summarised by l^n means
over the positive and the negative ones, and the valence is their difference.
"""

from __future__ import annotations

import numpy as np


def relative_value(mu: np.ndarray, q_n: float) -> np.ndarray:
    """mu'_s(e) = (mu_s(e) - q_n) / (1 - q_n).

    Parameters
    ----------
    mu : ndarray, any shape
        Perceived values mu_s(e) in [0, 1] (``appraisal.perceived_value``).
    q_n : float
        The neutral preference, < 1 (0.5 in Table 2).

    Returns
    -------
    ndarray, the shape of ``mu``
        mu'_s(e) in [-q_n / (1 - q_n), 1]: > 0 liked, < 0 disliked, 0 neutral.

    Notes
    -----
    Appendix B.6 'Action 1: Emotion expression', the first equation.
    """
    return (np.asarray(mu, dtype=float) - q_n) / (1.0 - q_n)


def _ln_mean(values: np.ndarray, mask: np.ndarray, n: float) -> np.ndarray:
    count = mask.sum(axis=-1)
    total = np.where(mask, np.power(np.abs(values), n), 0.0).sum(axis=-1)
    return np.where(count > 0, np.power(total / np.maximum(count, 1), 1.0 / n), 0.0)


def emotions(mu: np.ndarray, q_n: float, n: float) -> tuple[np.ndarray, np.ndarray]:
    """(e+, e-) over the last axis (the entities other than the subject).

    Parameters
    ----------
    mu : ndarray, shape (..., K)
        The subject's perceived values of the K entities it appraises (every
        entity but itself, from its own field).
    q_n : float
        The neutral preference (0.5 in Table 2).
    n : float
        The exponent of the l^n means (``ModelParams.emotion_exponent``, 7).

    Returns
    -------
    e_pos : ndarray, shape (...)
        e+ in [0, 1], the positive emotion.
    e_neg : ndarray, shape (...)
        e- >= 0, the negative emotion.

    Notes
    -----
    Appendix B.6 'Action 1: Emotion expression', equations (positive emotion)
    and (negative emotion), with nu = mu' (``relative_value``):

        e+ = (mean over M+ of nu^n)^(1/n),   M+ = {mu' >= 0},
        e- = (mean over M- of |nu|^n)^(1/n), M- = {mu' <= 0}.

    The paper writes the sum of (nu^n)^(1/n) over |M|^(1/n); its own choice of n
    (alpha^(1/n) = d) assumes this l^n mean, which we take (docs/model.md, row
    'e+ formula').  An empty set gives 0 (Table 2: e^0 = 0).
    """
    nu = relative_value(mu, q_n)
    return _ln_mean(nu, nu >= 0.0, n), _ln_mean(nu, nu <= 0.0, n)


def valence(mu: np.ndarray, q_n: float, n: float) -> np.ndarray:
    """v_s = e+ - e- (Appendix 'Action 1').

    Parameters
    ----------
    mu : ndarray, shape (..., K)
        The subject's perceived values of the K entities it appraises.
    q_n : float
        The neutral preference (0.5 in Table 2).
    n : float
        The exponent of the l^n means (7).

    Returns
    -------
    ndarray, shape (...)
        The expressed valence v_s, in [-q_n / (1 - q_n), 1].

    Notes
    -----
    Appendix B.6 'Action 1: Emotion expression': v_s = e_s^+ - e_s^- (``emotions``).
    """
    e_pos, e_neg = emotions(mu, q_n, n)
    return e_pos - e_neg


def exponent_for(alpha: float, d: float) -> float:
    """n = ln(alpha) / ln(d): the exponent giving e+ = d when a fraction alpha is liked.

    Parameters
    ----------
    alpha : float
        The fraction of entities the agent is indifferent to, in (0, 1).
    d : float
        The positive emotion expected then, in (0, 1).

    Returns
    -------
    float
        n, from e+ = alpha^(1/n) = d.

    Notes
    -----
    Appendix B.6 'Action 1: Emotion expression'.  The paper takes alpha = 1/2,
    d = 0.9, which gives 6.58, rounded to 7 (docs/model.md, row 'emotion
    exponent n').
    """
    return float(np.log(alpha) / np.log(d))
