"""Mechanism probes and a small-trial regression check of the paper's main effects.

The regression check runs the pure loop (the same trajectory as the services)
for a few fixed trial seeds per situation and asserts the direction of each
situation's main effect and that the mechanisms the paper manipulates decide
the subject's moves.  It fails when an effect or a mechanism disappears.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from pcm_lib.mechanisms import counterfactuals, first_move_changes, probe_run
from pcm_lib.simulation import make_minds, run, tick_metrics
from pcm_lib.stats import pairwise_contrast, t_ratio
from services.science.experiment import trial_seed
from services.runtime.node import RunSpec, resolve

SEED = 20261215


def _setup(situation: str, condition: str, trial: int, iterations: int | None = None):
    spec = RunSpec(situation, condition, trial_seed(SEED, trial), "t", Path("."))
    setup, initial, _ = resolve(spec)
    if iterations is not None:
        setup = setup.model_copy(update={"iterations": iterations})
    return setup, initial, spec.seed


def _end(setup, records, col: str) -> float:
    rows = [tick_metrics(setup, r) for r in records[59:70]]
    return float(np.mean([r[col] for r in rows]))


def test_counterfactuals_exist_only_for_the_mechanisms_a_decision_uses():
    setup, initial, seed = _setup("situation3", "no_def", 0)
    minds = make_minds(setup, initial, seed)
    assert set(counterfactuals(minds[0].problem(), minds[0].spec.prefs)) == {"dp_minus_one", "pred_off"}
    assert counterfactuals(minds[1].problem(), minds[1].spec.prefs) == {}  # dp 1, no Pred, own perspective
    setup, initial, seed = _setup("situation3", "sad", 0)
    prob = make_minds(setup, initial, seed)[0].problem()
    cfs = counterfactuals(prob)
    assert set(cfs) == {"dp_minus_one", "pred_off", "other_perspective_off", "scb_off"}
    assert cfs["dp_minus_one"].dp == prob.dp - 1 and not cfs["scb_off"].scb and cfs["scb_off"].dp == prob.dp
    off = cfs["other_perspective_off"].im[0]
    assert off[1] == 0.0 and off.sum() == pytest.approx(1.0)
    # a false belief: the world attributed to the other differs from the subject's; the counterfactual is the truth
    att = prob.attributed.copy()
    att[1, 2:, :2] = att[1, 2:, :2][::-1]
    from dataclasses import replace

    fb = replace(prob, attributed=att)
    tb = counterfactuals(fb)["true_belief"]
    np.testing.assert_array_equal(tb.attributed[1], prob.poses)


def test_a_move_the_counterfactual_still_prefers_is_no_change():
    setup, initial, seed = _setup("situation3", "sad", 1)
    mind = make_minds(setup, initial, seed)[0]
    prob = mind.problem()
    from pcm_lib.mechanisms import best_first_moves

    for name, cf in counterfactuals(prob).items():
        best = best_first_moves(cf)
        kept = int(np.flatnonzero(best)[0])
        assert first_move_changes(prob, kept)[name] is False
        if not best.all():
            assert first_move_changes(prob, int(np.flatnonzero(~best)[0]))[name] is True


def test_probe_follows_the_run_it_probes():
    setup, initial, seed = _setup("situation4", "fb", 2, iterations=8)
    plain = run(setup, initial, seed)
    probed, probes = probe_run(setup, initial, seed)
    assert [p.tick for p in probes] == list(range(8))
    for a, b in zip(plain, probed):
        np.testing.assert_array_equal(a.poses, b.poses)
        assert [d.move for d in a.decisions] == [d.move for d in b.decisions]
    assert all(p.held for p in probes[:3]) and not any(p.changes for p in probes[:3])
    assert all(set(p.changes) >= {"dp_minus_one", "pred_off", "other_perspective_off"} for p in probes[3:])


def test_pairwise_contrast_is_the_two_sample_t_with_pooled_d():
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([3.0, 4.0, 5.0, 6.5])
    c = pairwise_contrast(a, b)
    ref = sps.ttest_ind(b, a)
    assert c.t == pytest.approx(ref.statistic) and c.p == pytest.approx(ref.pvalue) and c.df == 6
    pooled = np.sqrt((a.var(ddof=1) * 3 + b.var(ddof=1) * 3) / 6)
    assert c.d == pytest.approx((b.mean() - a.mean()) / pooled)
    assert pairwise_contrast(b, a).d == pytest.approx(-c.d)
    assert t_ratio(-5.0, 10.0) == 0.5
    with pytest.raises(ValueError):
        pairwise_contrast(a[:1], b)


# --- regression: the main effects and mechanisms, fixed seeds --------------------------

def _trial_end(situation: str, condition: str, col: str, trial: int) -> float:
    setup, initial, seed = _setup(situation, condition, trial)
    return _end(setup, run(setup, initial, seed), col)


def _ends(situation: str, condition: str, col: str, trials: int) -> np.ndarray:
    return np.array([_trial_end(situation, condition, col, i) for i in range(trials)])


@pytest.mark.parametrize("situation, low, high, col, trials", [
    ("situation1", "dp3", "dp1", "aa_move_cube1", 3),  # deeper processing gets closer to the liked cube
    # one more level of imagination still helps: dp 3 goes around the disliked cube where dp 2
    # stops short, in about half the trials (docs/situations.md, 'Depth')
    ("situation1", "dp3", "dp2", "aa_move_cube1", 10),
    # ToM: the subject joins the other's cube; with the imagined step at the world's it does so in
    # about a third of the trials (docs/situations.md; here trials 4, 5 and 7 of the ten), so 3
    # trials would often hold none
    ("situation2", "tom", "no_tom", "aa_move_cube1", 10),
    ("situation3", "def", "sad", "aa_move_cube1", 3),  # social anxiety: kept away from the liked cube
    ("situation4", "fb", "tb", "aa_move_cube2", 3),  # only with the other's false belief does the subject take cube 2
])
def test_main_effect_holds_on_fixed_seeds(situation, low, high, col, trials):
    lo, hi = _ends(situation, low, col, trials), _ends(situation, high, col, trials)
    assert hi.mean() > lo.mean() + 0.05, (lo, hi)


def test_social_mechanisms_decide_the_subjects_moves():
    shares: dict[str, list[bool]] = {}
    for i in range(2):
        setup, initial, seed = _setup("situation3", "sad", i, iterations=30)
        for p in probe_run(setup, initial, seed)[1]:
            for k, v in p.changes.items():
                shares.setdefault(k, []).append(v)
    assert np.mean(shares["scb_off"]) >= 0.2 and np.mean(shares["other_perspective_off"]) >= 0.2, {
        k: np.mean(v) for k, v in shares.items()}


@pytest.mark.parametrize("situation, condition, mechanism, window, trials, chosen_against", [
    # preferences taken on through I^p decide the late moves of a subject that took them on:
    # trials 4 and 5 are two of the three of the first ten where 'tom' ends nearer cube 1 than
    # 'no_tom' (the test checks that they still are); in the other seven both end alike and the
    # preferences decide nothing
    ("situation2", "tom", "initial_prefs", (30, 69), (4, 5), ("no_tom", "aa_move_cube1")),
    ("situation4", "tb", "pred_off", (3, 29), (0, 1), None),  # the predicted other decides phase 1
])
def test_the_manipulated_mechanism_decides_moves(situation, condition, mechanism, window, trials, chosen_against):
    """``chosen_against`` (baseline condition, metric): the trials were chosen as ones where
    ``condition`` ends at least 0.1 nearer the target than the baseline, and still must."""
    if chosen_against is not None:
        baseline, col = chosen_against
        for i in trials:
            mine, base = (_trial_end(situation, c, col, i) for c in (condition, baseline))
            assert mine < base - 0.1, (i, mine, base)
    changed = []
    for i in trials:
        setup, initial, seed = _setup(situation, condition, i, iterations=window[1] + 1)
        changed += [p.changes[mechanism] for p in probe_run(setup, initial, seed, counterfactual_ticks=window)[1]
                    if mechanism in p.changes]
    assert len(changed) > 20 and np.mean(changed) >= 0.2, np.mean(changed)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # 6 iterations: the end window (60-70) is empty
def test_mechanism_trials_flag_sets_how_many_trials_are_probed(tmp_path, capsys):
    import csv
    import json
    import re

    from pcm_lib.scenario import builtin_path
    from services.cli import main

    short = tmp_path / "short.toml"  # situation 1 cut to 6 iterations: the flag's wiring, not the effects
    short.write_text(re.sub(r"(?m)^iterations = \d+", "iterations = 6", builtin_path("situation1").read_text()))
    off, two = tmp_path / "off", tmp_path / "two"
    assert main(["experiment", str(short), "--trials", "2", "--jobs", "1", "--mechanism-trials", "0",
                 "--out", str(off)]) == 0
    assert (off / "metrics.csv").exists() and not (off / "mechanisms.csv").exists()
    assert "mechanisms" not in json.loads((off / "stats.json").read_text())
    assert not list((off / "figures").glob("*_mechanisms.*"))
    assert main(["experiment", str(short), "--trials", "2", "--jobs", "1", "--mechanism-trials", "5",
                 "--out", str(two)]) == 0  # at most --trials
    with open(two / "mechanisms.csv") as f:
        probed = {(r["condition"], r["trial"]) for r in csv.DictReader(f)}
    assert probed == {(c, t) for c in ("dp1", "dp2", "dp3") for t in ("0", "1")}
    assert "mechanisms" in json.loads((two / "stats.json").read_text())
    figure = next((two / "figures").glob("*_mechanisms.png"))  # the bars of the shares, linked from the report
    assert figure.stat().st_size > 10_000 and f"(figures/{figure.name})" in (two / "report.md").read_text()
    with pytest.raises(SystemExit):
        main(["experiment", "situation1", "--mechanism-trials", "-1", "--out", str(tmp_path / "bad")])
    assert "--mechanism-trials" in capsys.readouterr().err


def test_shares_while_moving_end_at_the_subjects_last_effective_move():
    """On a real run the 'while moving' window runs from iteration 4 to the last move that changed the pose."""
    from pcm_lib.moves import MoveSet
    from services.science.analysis import EARLY, _while_moving

    setup, initial, seed = _setup("situation1", "dp2", 0)
    records, probes = probe_run(setup, initial, seed)
    names = MoveSet.from_params(setup.scene.params).names
    tr = {"iteration": np.array([p.tick + 1 for p in probes]), "held": np.array([int(p.held) for p in probes]),
          "move": np.array([p.move for p in probes]), "blocked": np.array([int(p.blocked) for p in probes])}
    mask = _while_moving(tr, names)
    poses = np.array([r.poses[0] for r in records])  # the pose each tick starts from
    changed = np.flatnonzero(np.any(poses[1:] != poses[:-1], axis=1)) + 1  # iterations whose move changed it
    last = changed.max() if len(changed) else EARLY[0] - 1
    assert last >= EARLY[0]  # the subject does move after the hold
    assert np.array_equal(mask, (tr["held"] == 0) & (tr["iteration"] >= EARLY[0]) & (tr["iteration"] <= last))
    assert mask.sum() < ((tr["held"] == 0) & (tr["iteration"] >= EARLY[0])).sum()  # it settles before 70


def test_shares_while_moving_restart_after_a_hold_and_count_a_standing_stretch_whole():
    from services.science.analysis import _while_moving

    names = ("stay", "forward", "left", "right")
    S, F, L = 0, 1, 2
    #            it: 1  2  3  4  5  6  7  8  9 10 11 12 13 14 15 16
    moves = np.array([S, S, S, F, L, F, S, F, S, S, S, F, S, S, S, S])
    blocked = np.array([0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0])
    held = np.array([1, 1, 1, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0])
    tr = {"iteration": np.arange(1, 17), "move": moves, "blocked": blocked, "held": held}
    got = np.flatnonzero(_while_moving(tr, names)) + 1
    # stretch 4-8: last effective move at 6 (8 is a blocked forward); stretch 11-13: 12; stretch 15-16 never
    # moves and counts whole; held iterations never count
    assert got.tolist() == [4, 5, 6, 11, 12, 15, 16]
