"""`pcm sweep`: a design over model parameters, each point an experiment, on a Dask cluster.

The clusters are real (dask.distributed, on 127.0.0.1): a LocalCluster the
test starts (one worker thread, to keep the CPU of a shared machine free), or
the one `pcm sweep` starts itself in a process that the test kills.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from services import cli  # noqa: E402
from services.science.analysis import rebuild  # noqa: E402
from services.science.experiment import run_experiment  # noqa: E402
from services.science.sweep import (SpecError, _sensitivity, analyse, design_points, load_spec, parse_spec,  # noqa: E402
                            point_metrics, result_path, run_sweep)

ROOT = Path(__file__).parent.parent
GRID = """
name = "test-grid"
situations = ["situation4"]
trials = 3
seed = 5
[fixed]
imagined_step_scale = 2.0
[grid]
turn_deg = [35.0, 45.0]
kappa = [15.0, 25.0]
"""


def local_cluster():
    return distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                    dashboard_address=None)


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("grid")
    (d / "spec.toml").write_text(GRID)
    with local_cluster() as cluster:
        summary = run_sweep(d / "spec.toml", d / "out", scheduler=cluster.scheduler_address, quiet=True)
    return d, summary


def test_grid_sweep_is_complete_and_equals_the_experiments(grid_sweep, tmp_path):
    d, summary = grid_sweep
    out = d / "out"
    assert summary == {"tasks": 4, "skipped": 0, "ran": 4}
    record = json.loads((out / "sweep.json").read_text())
    assert [p["params"] for p in record["points"]] == [
        {"turn_deg": a, "kappa": k} for a in (35.0, 45.0) for k in (15.0, 25.0)]
    assert record["seeds"]["seed"] == 5 and len(record["seeds"]["trial_seeds"]) == 3
    assert record["versions"]["dask"] and record["defaults"]["turn_deg"] == 40.0
    table = pd.read_parquet(out / "points.parquet")
    effects = table[table["kind"] == "effect"]
    # every point x situation x effect: fe, valence and three metrics per target (situation 4 has two)
    assert len(effects) == 4 * (2 + 3 * 2) and set(effects["point"]) == {"p0000", "p0001", "p0002", "p0003"}
    paper = effects[effects["paper_effect"]]
    assert len(paper) == 4 * 4 and paper["holds"].notna().all()
    np.testing.assert_allclose(paper["t_ratio"], paper["t"] / paper["paper_t"])
    # each point is the experiment `pcm experiment --seed 5 --trials 3 --param ...` runs
    for point in record["points"]:
        params = {"imagined_step_scale": 2.0, **point["params"]}
        exp = tmp_path / point["point"]
        run_experiment("situation4", exp, trials=3, seed=5, jobs=1, quiet=True, params=tuple(params.items()))
        stats = rebuild(exp)[0]
        assert point_metrics(out, point["point"], "situation4") == (exp / "metrics.csv").read_bytes()
        stored = json.loads(result_path(out, point["point"], "situation4").read_text())["stats"]
        assert stored == json.loads(json.dumps(stats))
        rows = effects[effects["point"] == point["point"]].set_index("effect")
        for e in stats["effects"]:
            name = e["metric"] + (f"_{e['target']}" if e["target"] else "")
            assert rows.loc[name, "t"] == e["t"] and rows.loc[name, "p"] == e["p"]
    # the four points differ (the parameters reach the minds)
    assert effects.groupby("point")["t"].sum().nunique() == 4


def test_analyse_writes_sensitivity_and_heat_maps(grid_sweep):
    out = grid_sweep[0] / "out"
    res = analyse(out)
    assert res["complete_points"] == 4 and res["effects"] == 4
    sens = pd.read_csv(out / "sensitivity.csv")
    ranges = sens[sens["index"] == "main_effect_range"]
    assert set(ranges["parameter"]) == {"turn_deg", "kappa"} and len(ranges) == 4 * 2
    # a main effect is the spread of the mean t over a parameter's values
    table = pd.read_parquet(out / "points.parquet")
    fe = table[(table["kind"] == "effect") & (table["effect"] == "fe")]
    by_turn = fe.groupby("turn_deg")["t"].mean()
    got = ranges[(ranges["effect"] == "situation4:fe") & (ranges["parameter"] == "turn_deg")]["value"].item()
    assert got == pytest.approx(by_turn.max() - by_turn.min())
    for ext in ("png", "pdf"):
        assert (out / "figures" / f"heatmap_turn_deg__kappa.{ext}").stat().st_size > 5_000
    assert "situation4:valence" in (out / "sensitivity.md").read_text()


def test_a_killed_sweep_resumes_without_redoing_its_points(tmp_path):
    (tmp_path / "spec.toml").write_text(GRID.replace("test-grid", "test-resume"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "sweep", str(tmp_path / "spec.toml"),
                             "--out", str(out), "--workers", "1"], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        first = out / "points" / "p0000" / "situation4.json"
        deadline = time.monotonic() + 600
        while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.exists(), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else "timed out"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep, its cluster and workers: one process group
        proc.wait()
    done = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (out / "points").glob("*/*.json")}
    assert 1 <= len(done) < 4 and not (out / "points.parquet").exists()
    with local_cluster() as cluster:
        summary = run_sweep(tmp_path / "spec.toml", out, scheduler=cluster.scheduler_address, quiet=True)
    assert summary == {"tasks": 4, "skipped": len(done), "ran": 4 - len(done)}
    for p, (mtime, data) in done.items():  # not redone, not rewritten
        assert p.stat().st_mtime_ns == mtime and p.read_bytes() == data
    assert len(list((out / "points").glob("*/*.json"))) == 4
    assert set(pd.read_parquet(out / "points.parquet")["point"]) == {"p0000", "p0001", "p0002", "p0003"}
    # a second rerun has nothing to do
    assert run_sweep(tmp_path / "spec.toml", out, quiet=True) == {"tasks": 4, "skipped": 4, "ran": 0}


@pytest.mark.parametrize("body, field", [
    ('[grid]\nturn_degs = [30.0]', "grid.turn_degs: unknown parameter"),
    ('[grid]\nturn_deg = []', "grid.turn_deg = []: an empty grid"),
    ('[grid]', "grid: empty"),
    ('[grid]\nq_n = [0.5, 1.5]', "grid.q_n = 1.5: Input should be less than 1"),
    ('[morris]\n[morris.bounds]\nkappa = [-1.0, 5.0]', "morris.bounds.kappa = -1.0"),
    ('[sobol]\nsamples = 6\n[sobol.bounds]\nkappa = [1.0, 5.0]\nq_n = [0.2, 0.4]', "sobol.samples = 6"),
])
def test_bad_specs_are_refused_naming_the_field_before_any_work(tmp_path, capsys, body, field):
    spec = tmp_path / "bad.toml"
    spec.write_text(f'situations = ["situation1"]\ntrials = 3\n{body}\n')
    rc = cli.main(["sweep", str(spec), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()  # nothing started, nothing written


def test_bad_worker_count_is_refused(tmp_path, capsys):
    (tmp_path / "spec.toml").write_text(GRID)
    assert cli.main(["sweep", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert "--workers 0" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_folder_takes_only_its_own_sweep(grid_sweep, tmp_path):
    other = tmp_path / "spec.toml"
    other.write_text(GRID.replace("kappa = [15.0, 25.0]", "kappa = [15.0, 30.0]"))
    with pytest.raises(SpecError, match="holds another sweep .*params"):
        run_sweep(other, grid_sweep[0] / "out", quiet=True)


def test_morris_and_sobol_designs_and_their_indices(tmp_path):
    bounds = {"turn_deg": [30.0, 50.0], "kappa": [10.0, 30.0], "gain_lambda": [15.0, 35.0]}
    spec = parse_spec({"situations": ["situation2"], "trials": 4, "seed": 2,
                       "morris": {"trajectories": 6, "levels": 4, "bounds": bounds}})
    points = design_points(spec)
    assert len(points) == 6 * (3 + 1) and points == design_points(spec)  # r (k + 1), seeded
    assert all(bounds[k][0] <= v <= bounds[k][1] for p in points for k, v in p.items())
    # an effect that depends on turn_deg only: Morris ranks turn_deg first, the others at 0
    record = {"points": [{"point": f"p{i:04d}", "params": p} for i, p in enumerate(points)]}
    y = pd.Series({f"p{i:04d}": 3.0 * p["turn_deg"] for i, p in enumerate(points)})
    rows = _sensitivity(spec.as_dict(), record, "s:fe", y, list(y.index))
    mu_star = {r[1]: r[3] for r in rows if r[2] == "mu_star"}
    assert mu_star["turn_deg"] > 0
    assert mu_star["kappa"] == 0.0 and mu_star["gain_lambda"] == 0.0
    spec = parse_spec({"situations": ["situation2"], "trials": 4, "sobol": {"samples": 64, "bounds": bounds}})
    points = design_points(spec)
    assert len(points) == 64 * (3 + 2)
    record = {"points": [{"point": f"p{i:04d}", "params": p} for i, p in enumerate(points)]}
    y = pd.Series({f"p{i:04d}": p["kappa"] + 0.1 * p["turn_deg"] for i, p in enumerate(points)})
    rows = _sensitivity(spec.as_dict(), record, "s:fe", y, list(y.index))
    st = {r[1]: r[3] for r in rows if r[2] == "ST"}
    assert st["kappa"] > 0.8 > 0.2 > st["turn_deg"] and abs(st["gain_lambda"]) < 0.05


def test_spec_files_resolve_scenarios_beside_them(tmp_path):
    src = ROOT / "pcm_lib" / "scenarios" / "situation2.toml"
    (tmp_path / "mine.toml").write_text(src.read_text())
    (tmp_path / "spec.toml").write_text('situations = ["mine.toml"]\ntrials = 2\n[grid]\nkappa = [10.0]\n')
    spec = load_spec(tmp_path / "spec.toml")
    assert spec.situations == (str((tmp_path / "mine.toml").resolve()),)
