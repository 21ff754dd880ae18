"""Appraisal: gamma, sigma, mu and the truncated-Gaussian KL, on the real functions."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate
from scipy.stats import truncnorm

from pcm_lib.appraisal import attention, kl_truncated_normal, perceived_value, uncertainty, view_kl
from pcm_lib.params import ModelParams

P = ModelParams()


def kl_by_quadrature(mu, var, mu0, var0):
    q = truncnorm(-mu / np.sqrt(var), (1 - mu) / np.sqrt(var), loc=mu, scale=np.sqrt(var))
    p = truncnorm(-mu0 / np.sqrt(var0), (1 - mu0) / np.sqrt(var0), loc=mu0, scale=np.sqrt(var0))
    return integrate.quad(lambda x: q.pdf(x) * (q.logpdf(x) - p.logpdf(x)), 0, 1, points=[mu], limit=400)[0]


@settings(max_examples=40, deadline=None)
@given(mu=st.floats(0.0, 1.0), var=st.floats(1e-3, 1.0), mu0=st.floats(0.5, 1.0), var0=st.floats(5e-3, 0.5))
def test_kl_closed_form_matches_quadrature(mu, var, mu0, var0):
    assert kl_truncated_normal(mu, var, mu0, var0) == pytest.approx(kl_by_quadrature(mu, var, mu0, var0),
                                                                    rel=1e-6, abs=1e-8)


@given(mu0=st.floats(0.0, 1.0), var0=st.floats(1e-3, 1.0))
def test_kl_is_zero_when_q_equals_p(mu0, var0):
    assert abs(kl_truncated_normal(mu0, var0, mu0, var0)) < 1e-9


@settings(max_examples=50)
@given(var=st.floats(1e-3, 1.0), a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_kl_grows_as_mu_moves_away_from_mu0(var, a, b):
    """P is centred on mu0 = 1: a mean further from it costs more, whatever the spread."""
    lo, hi = sorted((a, b))
    if hi - lo < 1e-6:
        return
    assert kl_truncated_normal(lo, var, P.mu0, P.sigma0) > kl_truncated_normal(hi, var, P.mu0, P.sigma0)


@settings(max_examples=50)
@given(mu=st.floats(0.5, 1.0), a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_curiosity_kl_grows_with_sigma_when_sigma0_small(mu, a, b):
    """Fig. 1b: with a confident prior, the same mu costs more the more uncertain it is.

    This holds for every mu >= q_n (a liked or neutral view).  Below about 0.45
    a wider Q reaches towards mu0 and costs less: a disliked entity is better
    seen blurred (docs/model.md), so the property is not asked of those mu.
    """
    lo, hi = sorted((a, b))
    lo, hi = max(lo, P.sigma0), max(hi, P.sigma0)
    if hi - lo < 1e-4:
        return
    assert kl_truncated_normal(mu, hi, P.mu0, P.sigma0) > kl_truncated_normal(mu, lo, P.mu0, P.sigma0)


def test_view_kl_floors_the_variance():
    assert view_kl(0.7, 0.0, P.mu0, P.sigma0, 1e-3) == pytest.approx(kl_truncated_normal(0.7, 1e-3, P.mu0, P.sigma0))


def test_attention_is_one_on_axis_and_falls_off():
    assert attention(0.0, 0.0, 3.0) == 1.0
    x = np.linspace(0, 10, 50)
    g = attention(x, 0.0, 3.0)
    assert np.all(np.diff(g) < 0)
    assert attention(3.0, 0.0, 3.0) == pytest.approx(np.exp(-1))


@given(d=st.floats(0.01, 100), e1=st.floats(0, 1), e2=st.floats(0, 1))
def test_uncertainty_in_unit_interval_and_grows_with_eccentricity(d, e1, e2):
    s1, s2 = uncertainty(d, e1, 20.0), uncertainty(d, e2, 20.0)
    assert 0.0 <= s1 <= 1.0
    if e1 < e2:
        assert s1 <= s2


def test_uncertainty_follows_loschky():
    """sigma = 1 - 2 exp(-kappa eps) / omega, clipped at certainty 1."""
    assert uncertainty(4.0, 0.0, 20.0) == pytest.approx(0.5)
    assert uncertainty(4.0, 0.05, 20.0) == pytest.approx(1 - 2 * np.exp(-1.0) / 4.0)
    assert uncertainty(1.0, 0.0, 20.0) == 0.0


@given(p=st.floats(0, 1), g=st.floats(0, 1), v=st.floats(0, 100))
def test_perceived_value_is_a_mean_of_preference_and_neutral(p, g, v):
    mu = perceived_value(p, g, v, 100.0, 0.5)
    assert min(p, 0.5) - 1e-12 <= mu <= max(p, 0.5) + 1e-12
    w = g * (v / 100.0) ** 0.25
    assert mu == pytest.approx(p * w + 0.5 * (1 - w))


def test_uncertainty_eases_a_disliked_view():
    """The other side of curiosity: for mu well below q_n, more uncertainty costs less."""
    assert kl_truncated_normal(0.2, 0.5, P.mu0, P.sigma0) < kl_truncated_normal(0.2, 0.05, P.mu0, P.sigma0)


def test_attended_share_falls_with_eccentricity_and_distance():
    """gamma (v_p / v_tot)^(1/4), what weighs a preference in mu, falls off-axis and with distance.

    (v_p alone does not fall with bearing at a fixed Euclidean distance: the chart's depth is the
    front coordinate, which shrinks off-axis; the attention gamma more than makes up for it.)
    Within the represented field: beyond its far plane (front > far_units) nothing is seen.
    """
    from pcm_lib.bodies import cozmo_body, cube_body
    from pcm_lib.perspective import Scene, view_fields

    sc = Scene(("viewer", "cube"), (cozmo_body(), cube_body()), 1, P)

    def share(d, b):
        ents = np.array([[[0, 0, 0], [d * np.cos(b), d * np.sin(b), 0]]])
        v = view_fields(sc, np.zeros(1, int), ents[:, 0], ents)
        return float(v.gamma[0, 1] * (v.v_p[0, 1] / sc.v_tot) ** 0.25)

    far_m = P.far_units * P.unit_m
    for d in (0.12, 0.3, 0.6, 0.9 * far_m):
        w = [share(d, b) for b in np.radians(np.arange(0, 60, 3))]
        assert all(x >= y - 1e-12 for x, y in zip(w, w[1:]))
        assert w[0] > 0 and w[-1] < w[0]
    dist = [share(d, 0.2) for d in np.linspace(0.12, 0.95 * far_m, 30)]
    assert all(x > y for x, y in zip(dist, dist[1:]))
