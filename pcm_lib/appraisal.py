"""Appraisal in a field of consciousness: gamma, sigma, mu, Q, P and their KL.

Sections: Appendix 'Attentional focalisation' (gamma), Model > 'Uncertainty with
respect to sensory evidence' (sigma, after Loschky et al.), Model > 'Perceived
value' and Appendix 'Perceived value' (mu), Appendix 'mu and sigma parameterise
probability distributions' (Q, P, D_KL).  Every function is a numpy ufunc-like
map over arrays of any shape.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import log_ndtr

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def attention(chart_up: np.ndarray, chart_right: np.ndarray, width: float) -> np.ndarray:
    """gamma(x, y) = exp(-(x^2 + y^2) / sigma^2) (Appendix 'Attentional focalisation').

    Parameters
    ----------
    chart_up : ndarray, any shape
        x: the up coordinate of the entity's centre in the viewer's projective
        chart, in chart units (model units divided by c z + 1).
    chart_right : ndarray, broadcastable with ``chart_up``
        y: the right coordinate of the same point, in chart units.
    width : float
        The paper's unnamed sigma of gamma, in chart units
        (``ModelParams.attention_width_units``; docs/model.md, row 'attention
        width sigma of gamma').

    Returns
    -------
    ndarray, the broadcast shape of ``chart_up`` and ``chart_right``
        gamma in (0, 1], 1 on the chart's axis.

    Notes
    -----
    Appendix B.3 'Attentional focalisation': for an entity centred on (x, y, z)
    in the subject's projective chart,

        gamma(x, y) = exp(-(x^2 + y^2) / sigma^2).

    The point where gamma is taken (the chart image of the body's volume
    centroid) is an open choice: docs/model.md, row 'point where gamma is taken'.
    """
    return np.exp(-(np.square(chart_up) + np.square(chart_right)) / width**2)


def acuity(eccentricity: np.ndarray, kappa: float) -> np.ndarray:
    """zeta = exp(-kappa eps) (Model > Uncertainty; kappa = 20 in Table 2).

    Parameters
    ----------
    eccentricity : ndarray, any shape
        eps, the eccentricity of the entity from the viewer's heading, in the unit
        set by ``ModelParams.eccentricity_scale`` (radians / pi by default;
        docs/model.md, row 'eccentricity eps in zeta').
    kappa : float
        The acuity constant of the subject's vision (20 in Table 2).

    Returns
    -------
    ndarray, the shape of ``eccentricity``
        zeta in (0, 1], dimensionless.

    Notes
    -----
    Section 4.2.2 'Uncertainty with respect to sensory evidence and epistemic
    drives' (after Loschky et al., 2005): zeta = exp(-kappa eps).
    """
    return np.exp(-kappa * np.asarray(eccentricity, dtype=float))


def uncertainty(distance_units: np.ndarray, eccentricity: np.ndarray, kappa: float) -> np.ndarray:
    """sigma_e = 1 - rho_e, rho_e = 2 zeta / omega (Model > Uncertainty).

    Parameters
    ----------
    distance_units : ndarray, any shape
        omega, the viewer-entity distance in model units (``ModelParams.unit_m``);
        floored at 1e-12.
    eccentricity : ndarray, broadcastable with ``distance_units``
        eps, as in ``acuity``.
    kappa : float
        The acuity constant (20 in Table 2).

    Returns
    -------
    ndarray, the broadcast shape of the inputs
        sigma_e in [0, 1], dimensionless: 0 is certain, 1 is no evidence.

    Notes
    -----
    Section 4.2.2 'Uncertainty with respect to sensory evidence and epistemic
    drives':

        sigma_e = 1 - rho_e,   rho_e = 2 zeta / omega,   zeta = exp(-kappa eps).

    rho is clipped to [0, 1] so that sigma stays an uncertainty in [0, 1]
    (docs/model.md, rows 'omega in rho' and 'rho outside [0, 1]').
    """
    omega = np.maximum(np.asarray(distance_units, dtype=float), 1e-12)
    rho = np.clip(2.0 * acuity(eccentricity, kappa) / omega, 0.0, 1.0)
    return 1.0 - rho


def perceived_value(preference: np.ndarray, gamma: np.ndarray, v_p: np.ndarray, v_tot: float, q_n: float) -> np.ndarray:
    """mu = p gamma (v_p / v_tot)^(1/4) + q_n (1 - gamma (v_p / v_tot)^(1/4)).

    Parameters
    ----------
    preference : ndarray, any shape
        p = q_{s,e}: the preference for the entity, in [0, 1].
    gamma : ndarray, broadcastable with ``preference``
        The attention weight of the entity (``attention``), in [0, 1].
    v_p : ndarray, broadcastable with ``preference``
        The entity's volume in the viewer's projective chart, in chart units^3
        (``volume.apparent_volume``).
    v_tot : float
        The reference volume, in chart units^3 (``volume.reference_volume``).
    q_n : float
        The neutral preference (0.5 in Table 2).

    Returns
    -------
    ndarray, the broadcast shape of the inputs
        mu, between q_n and p.

    Notes
    -----
    Section 4.3 'Perceived value and basic cost function' and Appendix B.5.1
    'Perceived value': the preference weighted by the attended quartic root of
    the entity's share of the field, the rest of the field being neutral,

        mu = p gamma v_p^(1/4) / v_tot^(1/4) + q_n (1 - gamma v_p^(1/4) / v_tot^(1/4)).

    The share v_p / v_tot is kept in [0, 1]: with a reference volume smaller
    than the field (``reference_volume_units3``) a near body could exceed it,
    and mu must stay between q_n and p (docs/model.md, row 'v_p / v_tot above 1').
    """
    w = gamma * np.power(np.clip(v_p / v_tot, 0.0, 1.0), 0.25)
    return preference * w + q_n * (1.0 - w)


def truncated_normal_moments(mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """log Z, E[x] and Var[x] of N(mean, var) truncated to [0, 1].

    Parameters
    ----------
    mean : ndarray, any shape
        The mean of the untruncated Gaussian, on the perceived-value axis.
    var : ndarray, broadcastable with ``mean``
        Its variance, > 0.

    Returns
    -------
    log_z : ndarray, the broadcast shape
        log(Phi(b) - Phi(a)), a = -mean / s, b = (1 - mean) / s, s = sqrt(var):
        the log of the mass of N(mean, var) on [0, 1], in nats.
    ex : ndarray, the broadcast shape
        The mean of the truncated law.
    vx : ndarray, the broadcast shape
        The variance of the truncated law.

    Notes
    -----
    The moments that give the closed-form KL of Appendix B.7.1 'mu and
    sigma parameterise probability distributions' (docs/model.md, row 'KL
    integration'): with phi the standard normal density, r = (phi(a) - phi(b)) / Z,

        E[x] = mean + s r,   Var[x] = var (1 + (a phi(a) - b phi(b)) / Z - r^2).
    """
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
    """log(Z_P sqrt(var_P)): the ideal state's part of the KL, a constant of the run.

    Parameters
    ----------
    mu0 : float
        mu_0, the mean of the ideal state P (docs/model.md, row 'P').
    var0 : float
        sigma_0, used as the variance of P, > 0.

    Returns
    -------
    float
        log Z_P + log sqrt(var0), in nats, Z_P the mass of N(mu0, var0) on [0, 1].

    Notes
    -----
    Appendix B.7.1 'mu and sigma parameterise probability distributions':
    P, of high value and low uncertainty, is the same for every agent, so this
    term of D_KL(Q || P) is computed once per run.
    """
    s0 = np.sqrt(var0)
    return float(_log_diff_ndtr(np.asarray((1.0 - mu0) / s0), np.asarray(-mu0 / s0)) + 0.5 * np.log(var0))


def kl_truncated_normal(mu: np.ndarray, var: np.ndarray, mu0: float, var0: float,
                        p_term: float | None = None) -> np.ndarray:
    """D_KL(Q(.|mu, sigma) || P) for Gaussians truncated to [0, 1], in closed form.

    Parameters
    ----------
    mu : ndarray, any shape
        The mean of Q (the perceived value).
    var : ndarray, broadcastable with ``mu``
        The variance of Q, > 0.
    mu0 : float
        The mean of P.
    var0 : float
        The variance of P, > 0.
    p_term : float or None, optional
        log(Z_P s_P) if already known (``ideal_log_normaliser``); computed if None.

    Returns
    -------
    ndarray, the broadcast shape of ``mu`` and ``var``
        D_KL(Q || P) >= 0, in nats.

    Notes
    -----
    Appendix B.7.1 'mu and sigma parameterise probability distributions':
    Q is a truncated Gaussian of mean mu and variance sigma, P the ideal state
    (mu_0, sigma_0) shared by all agents.  Both have the support [0, 1], so

        KL = log(Z_P s_P) - log(Z_Q s_Q) - E_Q[(x - mu)^2] / (2 var)
             + E_Q[(x - mu0)^2] / (2 var0).

    The closed form instead of a grid is an open choice (docs/model.md, row 'KL
    integration').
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

    Parameters
    ----------
    mu : ndarray, any shape
        The perceived value mu_s(e) in the field (``perceived_value``).
    sigma : ndarray, broadcastable with ``mu``
        The uncertainty sigma_s(e) in the field (``uncertainty``), in [0, 1].
    mu0 : float
        The mean of the ideal state P.
    sigma0 : float
        sigma_0 of P, used as its variance.
    variance_floor : float
        The least variance of Q (``ModelParams.variance_floor``).
    p_term : float or None, optional
        log(Z_P s_P) if already known (``ideal_log_normaliser``).

    Returns
    -------
    ndarray, the broadcast shape of ``mu`` and ``sigma``
        D_KL(Q(.|mu, sigma) || P), in nats.

    Notes
    -----
    Section 4.3 'Perceived value and basic cost function': for each move m,
    D_KL(Q(.|mu_{s,psi_s(m),q_s}, sigma_{s,psi_s(m)}) || P) is the building block
    of the cost.  sigma is used as the variance of Q, floored so that a perfectly
    certain view (sigma = 0 at close range) stays a proper distribution
    (docs/model.md, row 'sigma as variance of Q').
    """
    return kl_truncated_normal(mu, np.maximum(sigma, variance_floor), mu0, sigma0, p_term)


def view_kl_floats(mu: list[float], sigma: list[float], mu0: float, sigma0: float, variance_floor: float,
                   p_term: float) -> list[float]:
    """``view_kl`` of a few summands in Python floats, with ``p_term`` given: the same bits.

    Parameters
    ----------
    mu : list of float
        The perceived values, as ``view_kl`` takes them (flattened).
    sigma : list of float
        The uncertainties, one per value.
    mu0 : float
        The mean of P.
    sigma0 : float
        sigma_0 of P, used as its variance.
    variance_floor : float
        The least variance of Q.
    p_term : float
        log(Z_P s_P) (``ideal_log_normaliser``).

    Returns
    -------
    list of float
        D_KL(Q(.|mu, sigma) || P) of each summand, in nats: ``view_kl``'s floats.

    Notes
    -----
    Section 4.3 and Appendix B.7.1, as ``view_kl``, for a field's few entities:
    each sum, difference, product, quotient, square root, maximum and
    comparison is the IEEE operation numpy performs on each element, in the same
    order; each transcendental step (scipy's log_ndtr of the chosen bounds,
    numpy's exp, log1p and log) is the same function called on an array of the
    same values in the same order as in ``view_kl``, so the same kernels give
    the same bits, without some fifty calls on arrays of a few numbers.
    """
    var = [v if v >= variance_floor or v != v else variance_floor for v in sigma]  # np.maximum keeps a NaN
    s = [math.sqrt(v) if v >= 0.0 else math.nan for v in var]
    a = [(0.0 - m) / r for m, r in zip(mu, s)]
    b = [(1.0 - m) / r for m, r in zip(mu, s)]
    # _log_diff_ndtr(b, a): both bounds in the right tail by symmetry
    lb = log_ndtr(np.array([-x if x > 0 else y for x, y in zip(a, b)])).tolist()
    la = log_ndtr(np.array([-y if x > 0 else x for x, y in zip(a, b)])).tolist()
    tail = np.log1p(-np.exp(np.array([x - y for x, y in zip(la, lb)]))).tolist()
    log_z = [x + y for x, y in zip(lb, tail)]
    z = np.exp(np.array(log_z)).tolist()
    inv = float(_INV_SQRT_2PI)
    pa = [inv * x for x in np.exp(np.array([-0.5 * x * x for x in a])).tolist()]
    pb = [inv * x for x in np.exp(np.array([-0.5 * x * x for x in b])).tolist()]
    log_var = np.log(np.array(var)).tolist()
    out = []
    for m, v, r, x, y, px, py, zz, lz, lv in zip(mu, var, s, a, b, pa, pb, z, log_z, log_var):
        q = (px - py) / zz
        ex = m + r * q
        vx = v * (1.0 + (x * px - y * py) / zz - q * q)
        e_q = vx + (ex - m) * (ex - m)
        e_p = vx + (ex - mu0) * (ex - mu0)
        out.append(p_term - (lz + 0.5 * lv) - e_q / (2.0 * v) + e_p / (2.0 * sigma0))
    return out
