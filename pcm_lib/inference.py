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
    """g(v, q) = -q_n + (q_n - q) alpha + 1 / (1 + exp(-lambda f(v))), f(x) = x^power.

    Parameters
    ----------
    v : ndarray, any shape
        The valence v_a the other agent expressed, in [-1, 1].
    q : ndarray, broadcastable with ``v``
        The current preference q in [0, 1] being updated (p_{s,a,e}).
    q_n : float
        The neutral preference (0.5 in Table 2).
    alpha : float
        The paper's alpha (1).
    lam : float
        The paper's lambda (25).
    power : float
        The odd power of f (3): f(v) = sign(v) |v|^power (docs/model.md, row
        'valence sign of f').

    Returns
    -------
    ndarray, the broadcast shape of ``v`` and ``q``
        The gain g(v, q) to add to q, weighted by the certainty.

    Notes
    -----
    Appendix B.4 'Inverse inference on preferences':

        g(v, q) = -q_n + (q_n - q) alpha + 1 / (1 + exp(-lambda f(v))),

    with alpha = 1, lambda = 25 and f(x) = x^3.
    """
    v = np.asarray(v, dtype=float)
    f = np.sign(v) * np.power(np.abs(v), power)
    return -q_n + (q_n - q) * alpha + 1.0 / (1.0 + np.exp(-lam * f))


def certainty(sigma_sa: np.ndarray, sigma_ae: np.ndarray) -> np.ndarray:
    """c_{s,a,e} = (1 - sigma_{s,a}) (1 - sigma_{a,e}).

    Parameters
    ----------
    sigma_sa : ndarray, any shape
        sigma_{s,a}: the subject's uncertainty about agent a, in [0, 1].
    sigma_ae : ndarray, broadcastable with ``sigma_sa``
        sigma_{a,e}: a's uncertainty about entity e, in [0, 1], as the subject
        imagines it from a's field.

    Returns
    -------
    ndarray, the broadcast shape of the inputs
        The combined certainty c_{s,a,e} in [0, 1].

    Notes
    -----
    Appendix B.4 'Inverse inference on preferences': the combined certainty of s
    towards a towards e, c_{sae} = (1 - sigma_{sa})(1 - sigma_{ae}).
    """
    return (1.0 - np.asarray(sigma_sa)) * (1.0 - np.asarray(sigma_ae))


def update_attributed(p_sae: np.ndarray, v_a: np.ndarray, c_sae: np.ndarray, q_n: float, alpha: float,
                      lam: float, power: float) -> np.ndarray:
    """p^{t+1}_{s,a,e} = p^t_{s,a,e} + g(v^t_a, p^t_{s,a,e}) c_{s,a,e}, kept in [0, 1].

    Parameters
    ----------
    p_sae : ndarray, any shape
        p^t_{s,a,e}: the preferences s attributes to a, in [0, 1].
    v_a : ndarray, broadcastable with ``p_sae``
        The valence v^t_a agent a expressed.
    c_sae : ndarray, broadcastable with ``p_sae``
        The combined certainty c_{s,a,e} (``certainty``).
    q_n : float
        The neutral preference (0.5 in Table 2).
    alpha : float
        The alpha of ``gain`` (1).
    lam : float
        The lambda of ``gain`` (25).
    power : float
        The power of f in ``gain`` (3).

    Returns
    -------
    ndarray, the broadcast shape of the inputs
        p^{t+1}_{s,a,e} in [0, 1].

    Notes
    -----
    Appendix B.4 'Inverse inference on preferences', the first equation.  The
    clip to [0, 1] and which (a, e) are updated are open choices (docs/model.md,
    row 'attributed preferences updated').
    """
    return np.clip(p_sae + gain(v_a, p_sae, q_n, alpha, lam, power) * c_sae, 0.0, 1.0)


def update_own(p_s: np.ndarray, ip_row: np.ndarray, subject: int) -> np.ndarray:
    """q^{t+1}_{s,e} = I^p_{s,s,s} q^t_{s,e} + sum_{a != s} I^p_{s,s,a} p^t_{s,a,e}.

    Parameters
    ----------
    p_s : ndarray, shape (n_agents, n_entities)
        The subject's preference matrix p_{s,a,e}; row ``subject`` is q_s.
    ip_row : ndarray, shape (n_agents,)
        The subject's normalised preference-influence row I^p_{s,s,.}, summing to 1.
    subject : int
        The subject's index s, both as an agent and as an entity.

    Returns
    -------
    ndarray, shape (n_entities,)
        The new q_s.  The entry for the subject itself (its self-image, unused by
        any cost) is left as it was.

    Notes
    -----
    Appendix B.4 'Inverse inference on preferences', the last equation.  Since
    the row sums to 1 this is ip_row @ p_s.  Which entities it covers is an open
    choice (docs/model.md, row 'own-preference update').
    """
    q_new = np.asarray(ip_row, dtype=float) @ np.asarray(p_s, dtype=float)
    q_new[subject] = p_s[subject, subject]
    return q_new


def update_attributed_row(p_sae: list[float], v_a: float, sigma_sa: float, sigma_ae: list[float], own: int,
                          q_n: float, alpha: float, lam: float, power: float) -> tuple[list[float], list[float]]:
    """``update_attributed`` of one row under one valence, with its ``certainty``, in Python floats.

    Parameters
    ----------
    p_sae : list of float
        p^t_{s,a,.}: the row of preferences s attributes to a, in [0, 1].
    v_a : float
        The valence v^t_a agent a expressed.
    sigma_sa : float
        sigma_{s,a}, the subject's uncertainty about a.
    sigma_ae : list of float
        sigma_{a,.}, a's uncertainty about each entity.
    own : int
        a's own entity index: its c is 0 (an agent's self-image is not read
        from its valence).
    q_n : float
        q_n, as ``update_attributed`` takes it; so are the next three.
    alpha : float
        alpha of g.
    lam : float
        lambda of g.
    power : float
        The odd power of f in g.

    Returns
    -------
    p : list of float
        p^{t+1}_{s,a,.} in [0, 1].
    c : list of float
        The certainties c_{s,a,.}.

    Notes
    -----
    Appendix B.4 'Inverse inference on preferences', the first equation, for
    the few entities of a row: the same IEEE operations, in the same order,
    as ``certainty``, ``gain`` and ``update_attributed`` on arrays (numpy's
    exp and power on the one valence, products, sums and the clip in floats),
    so the same bits without a dozen calls on arrays of four numbers.
    """
    sign = 1.0 if v_a > 0.0 else -1.0 if v_a < 0.0 else 0.0 if v_a == 0.0 else v_a  # as np.sign
    f = sign * float(np.power(abs(v_a), power))
    rise = 1.0 / (1.0 + float(np.exp(-lam * f)))
    c = [(1.0 - sigma_sa) * (1.0 - s) for s in sigma_ae]
    c[own] = 0.0
    out = []
    for p, ce in zip(p_sae, c):
        x = p + (-q_n + (q_n - p) * alpha + rise) * ce
        out.append(x if x != x else 1.0 if x >= 1.0 else x if x > 0.0 else 0.0)  # as np.clip(x, 0, 1)
    return out, c
