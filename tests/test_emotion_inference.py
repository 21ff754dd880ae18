"""Emotion expression, inference of others' preferences, and the influence tensors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcm_lib.emotion import emotions, exponent_for, valence
from pcm_lib.inference import certainty, gain, update_attributed, update_attributed_row, update_own
from pcm_lib.influence import normalise_rows, self_only


def test_paper_example_half_indifferent_half_liked():
    """Appendix 'Action 1': a fraction 1/2 indifferent, the rest fully liked gives e+ ~ 0.9 at n = 7."""
    mu = np.array([0.5, 0.5, 1.0, 1.0])
    e_pos, e_neg = emotions(mu, 0.5, 7.0)
    assert e_pos == pytest.approx(0.5 ** (1 / 7))  # 0.906: the paper rounds n = 6.58 to 7
    assert abs(e_pos - 0.9) < 0.01
    assert e_neg == 0.0
    n_exact = exponent_for(0.5, 0.9)
    assert n_exact == pytest.approx(6.579, abs=1e-3)
    assert emotions(mu, 0.5, n_exact)[0] == pytest.approx(0.9)


@given(st.lists(st.floats(0, 1), min_size=1, max_size=8))
def test_valence_in_range_and_sign(mus):
    mu = np.array(mus)
    v = valence(mu, 0.5, 7.0)
    assert -1.0 <= v <= 1.0
    if (mu >= 0.5).all():
        assert v >= 0
    if (mu <= 0.5).all():
        assert v <= 0


def test_emotions_start_at_zero_for_a_neutral_scene():
    assert valence(np.full(3, 0.5), 0.5, 7.0) == 0.0


def test_gain_formula():
    # g(v, q) = -q_n + (q_n - q) alpha + sigmoid(lambda v^3)
    assert gain(0.0, 0.5, 0.5, 1.0, 25.0, 3.0) == pytest.approx(0.0)
    assert gain(0.5, 0.3, 0.5, 1.0, 25.0, 3.0) == pytest.approx(-0.5 + 0.2 + 1 / (1 + np.exp(-25 * 0.125)))


@settings(max_examples=60)
@given(p=st.floats(0.0, 0.6), v=st.floats(0.3, 1.0), c1=st.floats(0, 1), c2=st.floats(0, 1))
def test_positive_valence_raises_attributed_preference_weighted_by_certainty(p, v, c1, c2):
    lo, hi = sorted((c1, c2))
    p_lo = update_attributed(p, v, lo, 0.5, 1.0, 25.0, 3.0)
    p_hi = update_attributed(p, v, hi, 0.5, 1.0, 25.0, 3.0)
    assert p_lo >= p - 1e-12
    assert p_hi >= p_lo - 1e-12
    if hi > lo + 1e-6:
        assert p_hi > p_lo


def test_no_certainty_no_update():
    assert update_attributed(0.3, 1.0, 0.0, 0.5, 1.0, 25.0, 3.0) == 0.3
    assert certainty(1.0, 0.0) == 0.0 and certainty(0.0, 0.0) == 1.0


@given(st.lists(st.floats(0, 1), min_size=8, max_size=8))
def test_influence_row_one_zero_keeps_own_preferences(values):
    p = np.array(values).reshape(2, 4)
    q = update_own(p, np.array([1.0, 0.0]), subject=0)
    np.testing.assert_array_equal(q, p[0])


def test_own_preferences_move_towards_the_influencer():
    p = np.array([[0.5, 0.5, 0.3, 0.9], [0.5, 0.5, 0.9, 0.5]])
    row = normalise_rows(np.array([[1.0, 0.075], [0.0, 1.0]]))[0]
    q = update_own(p, row, subject=0)
    assert q[2] > 0.3 and q[3] < 0.9
    assert q[2] == pytest.approx(row[0] * 0.3 + row[1] * 0.9)


def test_normalise_rows_from_proportional_notation():
    t = normalise_rows(np.array([[1.0, 12.5], [0.0, 1.0]]))
    np.testing.assert_allclose(t.sum(axis=-1), 1.0)
    assert t[0, 1] == pytest.approx(12.5 / 13.5)
    with pytest.raises(ValueError):
        normalise_rows(np.array([[0.0, 0.0]]))
    with pytest.raises(ValueError):
        normalise_rows(np.array([[-1.0, 2.0]]))
    assert (self_only(2)[0] == np.eye(2)).all()


def _attributed_reference(p, v, sigma_sa, sigma_ae, own, q_n=0.5, alpha=1.0, lam=25.0, power=3.0):
    """certainty, then update_attributed: the plain path of update_attributed_row."""
    c = certainty(sigma_sa, np.array(sigma_ae))
    c[own] = 0.0
    return update_attributed(np.array(p), v, c, q_n, alpha, lam, power), c


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=2, max_size=6), st.floats(-1, 1), st.floats(0, 1),
       st.lists(st.floats(0, 1), min_size=6, max_size=6), st.integers(0, 5))
def test_the_row_update_in_floats_is_update_attributed_bit_for_bit(p, v, sigma_sa, sigma_ae, own):
    own %= len(p)
    sigma_ae = sigma_ae[: len(p)]
    want_p, want_c = _attributed_reference(p, v, sigma_sa, sigma_ae, own)
    got_p, got_c = update_attributed_row(p, v, sigma_sa, sigma_ae, own, 0.5, 1.0, 25.0, 3.0)
    assert np.array(got_p).tobytes() == want_p.tobytes() and np.array(got_c).tobytes() == want_c.tobytes()


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation2", None), ("situation4", "fb")])
def test_every_row_update_of_a_run_is_update_attributed_bit_for_bit(monkeypatch, situation, condition):
    """The minds' row updates during a run, against certainty and update_attributed on the same inputs."""
    from pcm_lib import mind as mind_module
    from pcm_lib.scenario import build, draw_layout, load_scenario
    from pcm_lib.simulation import run

    sc = load_scenario(situation)
    setup = build(sc, condition or next(iter(sc.conditions)))
    asked = []

    def row(p, v, sigma_sa, sigma_ae, own, *rest):
        out = update_attributed_row(p, v, sigma_sa, sigma_ae, own, *rest)
        asked.append(((list(p), v, sigma_sa, list(sigma_ae), own, *rest), out))
        return out

    monkeypatch.setattr(mind_module, "update_attributed_row", row)
    run(setup, draw_layout(sc, setup.scene, np.random.default_rng(5)), 5)
    assert len(asked) > 10
    for args, (got_p, got_c) in asked:
        want_p, want_c = _attributed_reference(*args)
        assert np.array(got_p).tobytes() == want_p.tobytes() and np.array(got_c).tobytes() == want_c.tobytes()
