"""Appraisal in a field of consciousness: gamma, sigma, mu, Q, P and their KL.

Sections: Appendix 'Attentional focalisation' (gamma), Model > 'Uncertainty with
respect to sensory evidence' (sigma, after Loschky et al.), Model > 'Perceived
value' and Appendix 'Perceived value' (mu), Appendix 'mu and sigma parameterise
probability distributions' (Q, P, D_KL).  Every function is a numpy ufunc-like
map over arrays of any shape.
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def attention(chart_up: np.ndarray, chart_right: np.ndarray, width: float) -> np.ndarray:
    """gamma(x, y) = exp(-(x^2 + y^2) / sigma^2) (Appendix 'Attentional focalisation').

    (x, y) are the up and right chart coordinates of the entity's centre;
    ``width`` is the paper's unnamed sigma of gamma (chart units).
    """
    return np.exp(-(np.square(chart_up) + np.square(chart_right)) / width**2)


def acuity(eccentricity: np.ndarray, kappa: float) -> np.ndarray:
    """zeta = exp(-kappa eps) (Model > Uncertainty; kappa = 20 in Table 2)."""
    return np.exp(-kappa * np.asarray(eccentricity, dtype=float))


def uncertainty(distance_units: np.ndarray, eccentricity: np.ndarray, kappa: float) -> np.ndarray:
    """sigma_e = 1 - rho_e, rho_e = 2 zeta / omega (Model > Uncertainty).

    omega is the viewer-entity distance in model units.  rho is clipped to
    [0, 1] so that sigma stays an uncertainty in [0, 1] (docs/model.md).
    """
    omega = np.maximum(np.asarray(distance_units, dtype=float), 1e-12)
    rho = np.clip(2.0 * acuity(eccentricity, kappa) / omega, 0.0, 1.0)
    return 1.0 - rho


def perceived_value(preference: np.ndarray, gamma: np.ndarray, v_p: np.ndarray, v_tot: float, q_n: float) -> np.ndarray:
    """mu = p gamma (v_p / v_tot)^(1/4) + q_n (1 - gamma (v_p / v_tot)^(1/4)).

    Model > 'Perceived value' (and its Appendix): the preference weighted by the
    attended quartic root of the entity's share of the field, the rest of the
    field being neutral.  The share v_p / v_tot is kept in [0, 1]: with a
    reference volume smaller than the field (``reference_volume_units3``) a
    near body could exceed it, and mu must stay between q_n and p.
    """
    w = gamma * np.power(np.clip(v_p / v_tot, 0.0, 1.0), 0.25)
    return preference * w + q_n * (1.0 - w)


def truncated_normal_moments(mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """log Z, E[x] and Var[x] of N(mean, var) truncated to [0, 1]."""
    s = np.sqrt(var)
    a = (0.0 - mean) / s
    b = (1.0 - mean) / s
    log_z = _log_diff_ndtr(b, a)
    z = np.exp(log_z)
    pa = _INV_SQRT_2PI * np.exp(-0.5 * a * a)
    pb = _INV_SQRT_2PI * np.exp(-0.5 * b * b)
    r = (pa - pb) / z
    ex = mean + s * r
    vx = var * (1.0 + (a * pa - b * pb) / z - r * r)
    return log_z, ex, vx


def _log_diff_ndtr(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """log(Phi(b) - Phi(a)) for b > a, accurate in both tails."""
    upper = a > 0  # both in the right tail: use symmetry
    lb = log_ndtr(np.where(upper, -a, b))  # choose the argument, then one call (not both branches)
    la = log_ndtr(np.where(upper, -b, a))
    return lb + np.log1p(-np.exp(la - lb))


def ideal_log_normaliser(mu0: float, var0: float) -> float:
    """log(Z_P sqrt(var_P)): the ideal state's part of the KL, a constant of the run."""
    s0 = np.sqrt(var0)
    return float(_log_diff_ndtr(np.asarray((1.0 - mu0) / s0), np.asarray(-mu0 / s0)) + 0.5 * np.log(var0))


def kl_truncated_normal(mu: np.ndarray, var: np.ndarray, mu0: float, var0: float,
                        p_term: float | None = None) -> np.ndarray:
    """D_KL(Q(.|mu, sigma) || P) for Gaussians truncated to [0, 1], in closed form.

    Appendix 'mu and sigma parameterise probability distributions': Q is a
    truncated Gaussian of mean mu and variance sigma, P the ideal state
    (mu_0, sigma_0) shared by all agents.  Both have the support [0, 1], so
    KL = log(Z_P s_P) - log(Z_Q s_Q) - E_Q[(x-mu)^2]/(2 var) + E_Q[(x-mu0)^2]/(2 var0).
    ``p_term``: log(Z_P s_P) if already known (``ideal_log_normaliser``).
    """
    mu = np.asarray(mu, dtype=float)
    var = np.asarray(var, dtype=float)
    log_zq, ex, vx = truncated_normal_moments(mu, var)
    if p_term is None:
        p_term = ideal_log_normaliser(mu0, var0)
    e_q = vx + np.square(ex - mu)
    e_p = vx + np.square(ex - mu0)
    return p_term - (log_zq + 0.5 * np.log(var)) - e_q / (2.0 * var) + e_p / (2.0 * var0)


def view_kl(mu: np.ndarray, sigma: np.ndarray, mu0: float, sigma0: float, variance_floor: float,
            p_term: float | None = None) -> np.ndarray:
    """The building block of the cost: KL of one entity in one field.

    sigma is used as the variance of Q, floored so that a perfectly certain view
    (sigma = 0 at close range) stays a proper distribution (docs/model.md).
    """
    return kl_truncated_normal(mu, np.maximum(sigma, variance_floor), mu0, sigma0, p_term)
