"""Experiments as the paper ran them: every condition, N trials, shared initial layouts.

Trial i of an experiment with seed S runs with the run seed ``trial_seed(S, i)``
in every condition, so all conditions of a trial share the initial layout and
the agents' random streams (the paper: 'all conditions within a given
situation and for a given trial shared the same initial positions').  Each
trial is a run of the pure loop ``pcm_lib.simulation`` (``direct``, default),
of the services on the in-process bus (``inproc``), or of every service in its
own process over Zenoh (``zenoh``); all three give the same metrics.

The first trials are also run once more in the pure loop with the subject's
decisions probed (``pcm_lib.mechanisms``: each mechanism removed alone, the
decision re-planned), into ``mechanisms.csv``.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pcm_lib.mechanisms import MECHANISMS, probe_run
from pcm_lib.scenario import build, condition_order, draw_layout

from pcm_lib.simulation import behaviour_metrics
from pcm_lib.simulation import run as simulate
from pcm_lib.trajectory import Trajectory

from ..runtime.deployment import load_simulated
from ..runtime.node import RunSpec, layout_rng, resolve
from .provenance import versions

SUBJECT = "agent1"
MECHANISM_TRIALS = 30  # trials per condition probed by default: enough for shares to a few percent


def trial_seed(seed: int, trial: int) -> int:
    """The run seed of trial ``trial``: layout and tie-breaking, shared by every condition."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def columns(targets: list[str], agents: list[str]) -> list[str]:
    """metrics.csv's header: the subject's metrics per target, then every agent's and target's pose."""
    cols = ["situation", "condition", "trial", "iteration", "fe", "valence"]
    for t in targets:
        cols += [f"aa_move_{t}", f"aa_look_{t}", f"ja_{t}"]
    cols += [f"{a}_{k}" for a in agents for k in ("x", "y", "theta")]
    return cols + [f"{t}_{k}" for t in targets for k in ("x", "y")]


def metric_rows(situation: str, condition: str, trial: int, targets: list[str], rows: list[dict],
                agents: list[str] | None = None) -> list[list]:
    """One CSV row per iteration (1-based, as in the paper) from a run's tick rows (all ticks at once).

    ``agents`` lists the subject first (default: the subject, then the other agents
    of the rows in their order); ``ja_{t}`` is the subject's joint attention
    with the others on t (``metrics.mean_joint_attention``: with one other, the paper's JA).
    """
    if not rows:
        return []
    if agents is None:
        agents = [SUBJECT] + [k for k in rows[0] if k not in ("tick", "poses", "entities", SUBJECT)]
    names = list(agents) + list(targets)
    poses = np.array([[r["entities"][n] for n in names] for r in rows], dtype=float)  # (T, A + targets, 3)
    subject = [r.get(SUBJECT) or {} for r in rows]
    return _rows(situation, condition, trial, targets, len(agents), [r["tick"] for r in rows], poses,
                 [d.get("fe", np.nan) for d in subject], [d.get("valence", np.nan) for d in subject])


def _rows(situation: str, condition: str, trial: int, targets: list[str], n_agents: int, ticks: list[int],
          poses: np.ndarray, fe: list, valence: list) -> list[list]:
    """metrics.csv's rows from every tick's poses (T, A + targets, 3), the subject first, and its FE and valence."""
    metrics = behaviour_metrics(poses, 0, list(range(1, n_agents)), {t: n_agents + k for k, t in enumerate(targets)})
    alone = np.full(len(ticks), np.nan)  # no joint attention without another agent
    per_target = np.array([metrics.get(f"{k}_{t}", alone) for t in targets for k in ("aa_move", "aa_look", "ja")],
                          dtype=float).reshape(-1, len(ticks)).T.tolist()
    agent_poses = poses[:, :n_agents].reshape(len(ticks), -1).tolist()
    target_xy = poses[:, n_agents:, :2].reshape(len(ticks), -1).tolist()
    return [[situation, condition, trial, t + 1, f, v, *m, *a, *c]
            for t, f, v, m, a, c in zip(ticks, fe, valence, per_target, agent_poses, target_xy)]


def recorded_params(sc, params) -> dict:
    """Every ModelParams field the trials run with, for experiment.json: ``model_params`` when every
    condition runs with the same (the paper's situations), else ``model_params_by_condition`` (a scenario
    whose conditions set ``[conditions.X.params]``) and ``model_params`` None."""
    by = {c: build(sc, c, dict(params)).scene.params.model_dump() for c in condition_order(sc)}
    first = next(iter(by.values()))
    if all(p == first for p in by.values()):
        return {"model_params": first}
    return {"model_params": None, "model_params_by_condition": by}


def agent_names(sc) -> list[str]:
    """The scenario's agents, the subject (agent1) first."""
    names = [e.name for e in sc.entities if e.kind == "agent"]
    if SUBJECT not in names:
        raise ValueError(f"{sc.name}: experiments need the subject named {SUBJECT!r} (agents: {names})")
    return [SUBJECT] + [a for a in names if a != SUBJECT]


@lru_cache(maxsize=16)
def _setup(scenario: str, mtime: int | None, condition: str, params: tuple) -> tuple:
    """A condition's scenario and setup, built once per process (every trial of it draws its own layout).

    ``mtime`` (of a scenario file) makes an edited file a new entry.  A setup is
    immutable but for the scene's memo of pure results, so trials share it.
    """
    sc = load_simulated(scenario)
    return sc, build(sc, condition, dict(params))


def _mtime(scenario: str) -> int | None:
    try:
        return os.stat(scenario).st_mtime_ns
    except OSError:
        return None  # a built-in name


def _direct_run(spec: RunSpec) -> tuple:
    sc, setup = _setup(spec.scenario, _mtime(spec.scenario), spec.condition, spec.params)
    initial = draw_layout(sc, setup.scene, layout_rng(spec.seed))
    return setup, initial, simulate(setup, initial, spec.seed)


def direct_rows(spec: RunSpec) -> list[dict]:
    """A run's tick rows (as the bus transports record them) from the pure loop, ``pcm_lib.simulation``.

    The same minds, perception rule and world as the services, without the bus:
    the same metrics for the same seed (tests/test_speed_fixture.py).
    """
    setup, initial, records = _direct_run(spec)
    return Trajectory.of_records(setup, spec.seed, initial, records).json_rows()


def direct_metric_rows(spec: RunSpec, situation: str, trial: int, targets: list[str],
                       agents: list[str]) -> list[list]:
    """``metric_rows`` of ``direct_rows``, read off the pure loop's records without the rows between.

    The same floats: the records' poses, and the subject's FE and valence as
    ``Trajectory`` keeps them (``float``).
    """
    setup, _, records = _direct_run(spec)
    if not records:
        return []
    names = list(setup.scene.names)
    missing = [n for n in list(agents) + list(targets) if n not in names]
    if missing:
        raise KeyError(f"{spec.scenario}: no entity {missing[0]!r} (entities: {names})")
    at = [names.index(n) for n in list(agents) + list(targets)]
    poses = np.array([rec.poses for rec in records], dtype=float)[:, at]
    s = names.index(SUBJECT)
    return _rows(situation, spec.condition, trial, targets, len(agents), [rec.tick for rec in records], poses,
                 [float(rec.decisions[s].fe) for rec in records], [float(rec.decisions[s].valence) for rec in records])


def run_trial(scenario: str, situation: str, condition: str, seed: int, trial: int, transport: str,
              targets: list[str], params: tuple = (), agents: tuple[str, ...] = (SUBJECT, "agent2")) -> list[list]:
    spec = RunSpec(scenario, condition, trial_seed(seed, trial), f"x{seed}t{trial}{condition}"[:64],
                   Path(tempfile.gettempdir()) / "pcm-experiment" / f"{os.getpid()}-{situation}-{condition}-{trial}",
                   params=params)
    if transport == "direct":
        return direct_metric_rows(spec, situation, trial, targets, list(agents))
    if transport == "zenoh":
        from ..runtime.launcher import Launcher

        rc = asyncio.run(Launcher(spec, quiet=True).run())
        rows = json.loads((spec.out / "trajectory.json").read_text())
    else:
        from ..runtime.inproc import run_inproc

        rc, rows = asyncio.run(run_inproc(spec, quiet=True, record=False))
    if rc != 0:
        raise RuntimeError(f"{situation}/{condition} trial {trial} did not complete (exit {rc})")
    return metric_rows(situation, condition, trial, targets, rows, list(agents))


def run_tasks(tasks: list[tuple[str, int]], jobs: int, desc: str, quiet: bool, fn, args_of) -> dict:
    """``fn(*args_of(cond, trial))`` for every (condition, trial) of ``tasks``, in ``jobs`` processes
    (this one when ``jobs`` <= 1), with a progress bar; results by task."""
    results: dict[tuple[str, int], list[list]] = {}
    bar = tqdm(total=len(tasks), desc=desc, unit="run", disable=quiet or None, dynamic_ncols=True)
    try:
        if jobs <= 1:
            for task in tasks:
                results[task] = fn(*args_of(*task))
                bar.update()
        else:
            with ProcessPoolExecutor(jobs) as pool:
                futs = {pool.submit(fn, *args_of(*task)): task for task in tasks}
                for fut in as_completed(futs):
                    results[futs[fut]] = fut.result()
                    bar.update()
    finally:
        bar.close()
    return results


def run_experiment(scenario: str, out: Path, trials: int = 100, seed: int = 0, jobs: int = 1,
                   transport: str = "direct", quiet: bool = False, params: tuple = (), frame: bool = False,
                   mechanism_trials: int | None = MECHANISM_TRIALS):
    """Run every condition x trial of a scenario; append to ``out/metrics.csv``; return its path.

    ``frame=True`` returns this call's rows of metrics.csv as a pandas DataFrame instead.
    The first ``mechanism_trials`` trials of each condition (all when None, none
    when 0) are also probed (``run_mechanisms``) into ``out/mechanisms.csv``.
    """
    sc = load_simulated(scenario)
    targets = list(sc.targets)
    agents = tuple(agent_names(sc))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "metrics.csv"
    cols = columns(targets, list(agents))
    if path.exists():
        with open(path) as f:
            head = next(csv.reader(f), None)
        if head != cols:
            raise ValueError(f"{path} holds other columns ({head}); use another --out")
    else:
        with open(path, "w", newline="") as f:
            csv.writer(f).writerow(cols)
    tasks = [(cond, i) for i in range(trials) for cond in condition_order(sc)]
    started = time.perf_counter()
    results = run_tasks(tasks, jobs, sc.name, quiet, run_trial,
                        lambda cond, i: (scenario, sc.name, cond, seed, i, transport, targets, params, agents))
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        for key in tasks:  # a fixed order, whatever order the jobs finished in
            w.writerows(results[key])
    meta_path = out / "experiment.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {"runs": []}
    meta["runs"].append({"scenario": scenario, "situation": sc.name, "trials": trials, "seed": seed, "jobs": jobs,
                         "transport": transport, "params": dict(params), "wall_time_s": round(time.perf_counter() - started, 2),
                         "versions": versions(), **recorded_params(sc, params)})
    meta_path.write_text(json.dumps(meta, indent=1))
    n_probe = trials if mechanism_trials is None else min(trials, mechanism_trials)
    if n_probe > 0:
        run_mechanisms(scenario, out, n_probe, seed, jobs, quiet, params)
    if frame:
        from pcm_lib.trajectory import pandas

        return pandas().DataFrame([row for key in tasks for row in results[key]], columns=cols)
    return path


# --- mechanism probes (pcm_lib.mechanisms) ----------------------------------------------

def mechanism_columns(names: list[str], agents: list[str]) -> list[str]:
    cols = ["situation", "condition", "trial", "iteration", "held", "move", "blocked", "mutual", "fe_other"]
    cols += [f"valence_{a}" for a in agents]
    cols += [f"mech_{m}" for m in MECHANISMS]
    for prefix in ("c", "own_pref", "other_pref"):
        cols += [f"{prefix}_{n}" for n in names]
    return cols


def probe_trial(scenario: str, situation: str, condition: str, seed: int, trial: int,
                params: tuple = ()) -> list[list]:
    """One trial of the pure loop with the subject's decisions probed: one row per iteration (1-based)."""
    spec = RunSpec(scenario, condition, trial_seed(seed, trial), f"m{seed}t{trial}{condition}"[:64],
                   Path(tempfile.gettempdir()) / "pcm-mechanisms", params=params)
    setup, initial, _ = resolve(spec)
    _, probes = probe_run(setup, initial, spec.seed)
    rows = []
    for p in probes:
        row = [situation, condition, trial, p.tick + 1, int(p.held), p.move, int(p.blocked), int(p.mutual), p.fe_other]
        row += [float(v) for v in p.valences]
        row += [int(p.changes[m]) if m in p.changes else "" for m in MECHANISMS]
        row += [*map(float, p.certainty), *map(float, p.own_prefs), *map(float, p.other_prefs)]
        rows.append(row)
    return rows


def run_mechanisms(scenario: str, out: Path, trials: int, seed: int = 0, jobs: int = 1, quiet: bool = False,
                   params: tuple = ()) -> Path | None:
    """Probe ``trials`` trials of every condition (the same trial seeds as the experiment) into mechanisms.csv.

    Nothing is probed (None) in a scenario with a single agent.
    """
    sc = load_simulated(scenario)
    setup = build(sc, condition_order(sc)[0], dict(params))
    if setup.scene.n_agents < 2:
        return None  # the probe follows the subject and the other agent
    names = list(setup.scene.names)
    cols = mechanism_columns(names, names[: setup.scene.n_agents])
    path = out / "mechanisms.csv"
    tasks = [(cond, i) for i in range(trials) for cond in condition_order(sc)]
    results = run_tasks(tasks, jobs, f"{sc.name} probes", quiet, probe_trial,
                        lambda cond, i: (scenario, sc.name, cond, seed, i, params))
    new = not path.exists()
    if not new:
        with open(path) as f:
            if next(csv.reader(f), None) != cols:
                raise ValueError(f"{path} holds other columns; use another --out")
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(cols)
        for key in tasks:
            w.writerows(results[key])
    return path
