"""The notebook API: pcm_lib.run -> Trajectory -> DataFrame, and the experiment's DataFrame."""

from __future__ import annotations

import asyncio
import csv
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import pcm_lib
from pcm_lib.scenario import builtin_path
from services.science.experiment import metric_rows, run_experiment
from services.runtime.inproc import run_inproc
from services.runtime.node import RunSpec

DOC = Path(__file__).resolve().parents[1] / "docs" / "notebook.md"


def short_scenario(tmp_path: Path, name: str, iterations: int) -> str:
    text = builtin_path(name).read_text().replace("iterations = 70", f"iterations = {iterations}", 1)
    path = tmp_path / f"{name}-{iterations}.toml"
    path.write_text(text)
    return str(path)


def test_run_is_the_services_trajectory(tmp_path):
    """pcm_lib.run gives, tick for tick, what the services give on the in-process bus."""
    scenario = short_scenario(tmp_path, "situation3", 12)
    traj = pcm_lib.run(scenario, "sad", seed=5)
    rc, rows = asyncio.run(run_inproc(RunSpec(scenario, "sad", 5, "nb5", tmp_path / "run"), quiet=True,
                                      record=False))
    assert rc == 0 and len(traj) == len(rows) == 12
    assert traj.json_rows() == rows  # one trajectory model: the same rows to the last bit
    for k, row in enumerate(rows):
        for i, a in enumerate(traj.agents):
            assert list(traj.poses[k, i]) == row["poses"][a] and traj.moves[k][i] == row[a]["move"]
            assert (traj.fe[k, i], traj.valence[k, i]) == (row[a]["fe"], row[a]["valence"])
    # the table holds the experiment's metrics of agent1, row for row
    df = traj.to_pandas()
    assert len(df) == 12 * len(traj.agents) and set(df.agent) == set(traj.agents)
    targets = ["cube1", "cube2"]
    expected = metric_rows("situation3", "sad", 0, targets, rows)
    a1 = df[df.agent == "agent1"].reset_index(drop=True)
    names = ["fe", "valence"] + [f"{m}_{t}" for t in targets for m in ("aa_move", "aa_look", "ja")]
    for k, exp in enumerate(expected):
        assert a1.iteration[k] == exp[3] == k + 1
        np.testing.assert_allclose([a1[n][k] for n in names], exp[4:4 + len(names)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.fe, df.pivot(index="iteration", columns="agent", values="fe").to_numpy())
    assert traj.poses.shape == (12, 4, 3) and traj.valence.shape == (12, 2)


def test_run_is_reproducible_and_seeds_differ():
    a = pcm_lib.run("situation2", "tom", seed=3).to_pandas()
    b = pcm_lib.run("situation2", "tom", seed=3).to_pandas()
    c = pcm_lib.run("situation2", "tom", seed=4).to_pandas()
    pd.testing.assert_frame_equal(a, b)
    assert not np.allclose(a[["x", "y"]].to_numpy(), c[["x", "y"]].to_numpy())


def test_bad_condition_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown condition 'dp9'"):
        pcm_lib.run("situation1", "dp9")


def test_to_pandas_without_pandas_says_how_to_get_it(monkeypatch):
    traj = pcm_lib.run("situation1", "dp1", seed=0)
    monkeypatch.setitem(__import__("sys").modules, "pandas", None)  # import pandas now fails
    with pytest.raises(ImportError, match=r"pcm\[notebook\]"):
        traj.to_pandas()
    assert traj.rows()[0]["iteration"] == 1  # the rows need no pandas


def test_experiment_frame_is_its_metrics_csv(tmp_path):
    scenario = short_scenario(tmp_path, "situation1", 4)
    out = tmp_path / "exp"
    df = run_experiment(scenario, out, trials=2, seed=1, quiet=True, frame=True)
    with open(out / "metrics.csv") as f:
        rows = list(csv.reader(f))
    assert list(df.columns) == rows[0] and len(df) == len(rows) - 1 == 3 * 2 * 4
    back = pd.read_csv(out / "metrics.csv")
    pd.testing.assert_frame_equal(df, back, check_dtype=False)
    assert sorted(set(df.condition)) == ["dp1", "dp2", "dp3"]


def test_the_notebook_doc_runs(tmp_path, monkeypatch):
    """Every python block of docs/notebook.md, in order, in one namespace."""
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) == 2
    first = [ln for ln in blocks[0].splitlines() if ln.strip()]
    assert len(first) < 20  # a run, a plot and a comparison of two conditions
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg")
    ns: dict = {}
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), ns)
    assert (tmp_path / "fe.png").stat().st_size > 1000
    assert len(ns["df"]) == 70 * 2
    assert sorted(set(ns["end"].condition)) == ["no_def", "sad"] and len(ns["end"]) == 2 * 5 * 11
    assert (tmp_path / "results" / "s1" / "metrics.csv").exists() and len(ns["m"]) == 3 * 70
