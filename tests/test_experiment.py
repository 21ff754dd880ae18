"""Experiments, statistics and reports."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from pcm_lib.stats import END_WINDOW, end_state, linear_trend, mean_and_se
from services.science.analysis import load_metrics, rebuild
from services.science.experiment import columns, run_experiment, trial_seed


def test_linear_trend_df_and_two_condition_equivalence():
    rng = np.random.default_rng(0)
    three = {c: rng.normal(m, 1.0, 100) for c, m in zip("abc", (0.0, 0.5, 1.0))}
    tr = linear_trend(three, list("abc"))
    assert tr.df == 298 and tr.t > 5 and tr.p < 1e-6
    assert linear_trend(three, list("cba")).t == pytest.approx(-tr.t)
    two = {"x": rng.normal(0, 1, 100), "y": rng.normal(0.3, 1, 100)}
    tr2 = linear_trend(two, ["x", "y"])
    ref = sps.ttest_ind(two["y"], two["x"])  # the two-sample t-test with pooled variance
    assert tr2.df == 198 and tr2.t == pytest.approx(ref.statistic) and tr2.p == pytest.approx(ref.pvalue)
    null = linear_trend({c: rng.normal(0, 1, 100) for c in "abc"}, list("abc"))
    assert abs(null.t) < 4


def test_end_state_and_standard_error():
    it = np.arange(1, 71)
    assert end_state(it.astype(float), it) == pytest.approx(65.0)  # iterations 60..70
    assert END_WINDOW == (60, 70)
    m, se = mean_and_se(np.array([[1.0, 2.0], [3.0, 6.0]]))
    np.testing.assert_allclose(m, [2.0, 4.0])
    np.testing.assert_allclose(se, [np.sqrt(2) / np.sqrt(2), np.sqrt(8) / np.sqrt(2)])


def test_experiment_writes_metrics_stats_figures_and_report(tmp_path):
    out = tmp_path / "s1"
    run_experiment("situation1", out, trials=2, seed=7, jobs=1, quiet=True)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert list(rows[0]) == columns(["cube1", "cube2"], ["agent1", "agent2"])
    assert len(rows) == 3 * 2 * 70
    for trial in ("0", "1"):  # every condition of a trial starts from the same layout
        firsts = [r for r in rows if r["trial"] == trial and r["iteration"] == "1"]
        assert len({(r["agent1_x"], r["agent1_theta"], r["cube1_x"], r["agent2_y"]) for r in firsts}) == 1
    assert {r["condition"] for r in rows} == {"dp1", "dp2", "dp3"}
    stats = rebuild(out)[0]
    assert stats["situation"] == "situation1" and stats["trials"] == 2 and stats["seed"] == 7
    fe = next(e for e in stats["effects"] if e["metric"] == "fe")
    assert fe["conditions"] == ["dp1", "dp2", "dp3"] and fe["df"] == 4
    for name in ("situation1_paths", "situation1_timecourses"):
        for ext in ("png", "pdf"):
            assert (out / "figures" / f"{name}.{ext}").stat().st_size > 10_000
    report = (out / "report.md").read_text()
    assert "paper t" in report and "-23.19" in report
    before = (out / "stats.json").read_text()
    (out / "stats.json").unlink()
    for f in (out / "figures").iterdir():
        f.unlink()
    # pcm report rebuilds everything from metrics.csv alone
    rc = subprocess.run([sys.executable, "-m", "services.cli", "report", str(out)], capture_output=True, text=True,
                        cwd=Path(__file__).parent.parent)
    assert rc.returncode == 0, rc.stderr
    assert json.loads((out / "stats.json").read_text()) == json.loads(before)
    assert (out / "figures" / "situation1_paths.png").exists()


def test_trials_differ_but_are_reproducible():
    assert trial_seed(0, 1) == trial_seed(0, 1)
    assert len({trial_seed(0, i) for i in range(100)}) == 100
    assert trial_seed(0, 1) != trial_seed(1, 1)


def test_zenoh_transport_gives_the_same_metrics(tmp_path):
    a, b = tmp_path / "inproc", tmp_path / "zenoh"
    run_experiment("situation2", a, trials=1, seed=3, jobs=1, transport="inproc", quiet=True)
    run_experiment("situation2", b, trials=1, seed=3, jobs=1, transport="zenoh", quiet=True)
    da, db = load_metrics(a / "metrics.csv"), load_metrics(b / "metrics.csv")
    for cond in ("no_tom", "tom"):
        ta, tb = da["situation2"]["conditions"][cond][0], db["situation2"]["conditions"][cond][0]
        for col in ta:
            np.testing.assert_allclose(ta[col], tb[col], rtol=0, atol=1e-12, err_msg=f"{cond} {col}")


@pytest.mark.parametrize("situation", ["situation1", "situation4", "crowd"])
def test_direct_metric_rows_are_those_of_the_pure_loops_tick_rows(tmp_path, situation):
    """The pure loop's rows read off its records, against ``metric_rows`` of its trajectory's rows, repr for repr."""
    from pcm_lib.scenario import condition_order, load_scenario
    from services.science.experiment import RunSpec, agent_names, direct_metric_rows, direct_rows, metric_rows

    sc = load_scenario(situation)
    agents, targets = agent_names(sc), list(sc.targets)
    for cond in condition_order(sc)[:2]:
        spec = RunSpec(situation, cond, trial_seed(0, 3), "t", tmp_path)
        want = metric_rows(sc.name, cond, 3, targets, direct_rows(spec), agents)
        got = direct_metric_rows(spec, sc.name, 3, targets, agents)
        assert len(got) == sc.iterations and repr(got) == repr(want)
    with pytest.raises(KeyError, match="cube9"):
        direct_metric_rows(spec, sc.name, 3, ["cube9"], agents)


def test_experiment_json_records_each_condition_s_parameters_where_conditions_differ():
    from pcm_lib.params import ModelParams
    from pcm_lib.scenario import load_scenario
    from services.science.experiment import recorded_params

    sc = load_scenario("situation1")
    assert recorded_params(sc, {"kappa": 21.0}) == {"model_params": ModelParams(kappa=21.0).model_dump()}
    sc.conditions["dp2"].params["turn_deg"] = 30.0
    got = recorded_params(sc, {})
    assert got["model_params"] is None
    assert {c: p["turn_deg"] for c, p in got["model_params_by_condition"].items()} == {"dp1": 40.0, "dp2": 30.0,
                                                                                     "dp3": 40.0}
