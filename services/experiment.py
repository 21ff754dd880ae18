"""Experiments as the paper ran them: every condition, N trials, shared initial layouts.

Trial i of an experiment with seed S runs with the run seed ``trial_seed(S, i)``
in every condition, so all conditions of a trial share the initial layout and
the agents' random streams (the paper: 'all conditions within a given
situation and for a given trial shared the same initial positions').  Each
trial is a run of the services, on the in-process bus (default) or with every
service in its own process over Zenoh; both give the same metrics.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pcm_lib.metrics import aa_look, aa_move, mean_joint_attention
from pcm_lib.scenario import condition_order, load_scenario

from .node import RunSpec

SUBJECT = "agent1"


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
    """One CSV row per iteration (1-based, as in the paper) from a run's tick rows.

    ``agents`` lists the subject first (default: the subject, then the other agents
    of the rows' ``poses`` in their order); ``ja_{t}`` is the subject's joint attention
    with the others on t (``metrics.mean_joint_attention``: with one other, the paper's JA).
    """
    if agents is None:
        agents = [SUBJECT] + [a for a in (rows[0]["poses"] if rows else ()) if a != SUBJECT]
    out = []
    for r in rows:
        ents = r["entities"]
        poses = [np.array(ents[a]) for a in agents]
        s, others = poses[0], np.array(poses[1:])
        d = r.get(SUBJECT) or {}
        row = [situation, condition, trial, r["tick"] + 1, d.get("fe", np.nan), d.get("valence", np.nan)]
        for t in targets:
            c = np.array(ents[t])
            row += [float(aa_move(s, c)), float(aa_look(s, c)), float(mean_joint_attention(s, others, c))]
        out.append(row + [float(v) for p in poses for v in p] + [float(ents[t][k]) for t in targets for k in (0, 1)])
    return out


def agent_names(sc) -> list[str]:
    """The scenario's agents, the subject (agent1) first."""
    names = [e.name for e in sc.entities if e.kind == "agent"]
    if SUBJECT not in names:
        raise ValueError(f"{sc.name}: experiments need the subject named {SUBJECT!r} (agents: {names})")
    return [SUBJECT] + [a for a in names if a != SUBJECT]


def run_trial(scenario: str, situation: str, condition: str, seed: int, trial: int, transport: str,
              targets: list[str], params: tuple = (), agents: tuple[str, ...] = (SUBJECT, "agent2")) -> list[list]:
    spec = RunSpec(scenario, condition, trial_seed(seed, trial), f"x{seed}t{trial}{condition}"[:64],
                   Path(tempfile.gettempdir()) / "pcm-experiment" / f"{os.getpid()}-{situation}-{condition}-{trial}",
                   params=params)
    if transport == "zenoh":
        from .launcher import Launcher

        rc = asyncio.run(Launcher(spec, quiet=True).run())
        rows = json.loads((spec.out / "trajectory.json").read_text())
    else:
        from .launcher import run_inproc

        rc, rows = asyncio.run(run_inproc(spec, quiet=True, record=False))
    if rc != 0:
        raise RuntimeError(f"{situation}/{condition} trial {trial} did not complete (exit {rc})")
    return metric_rows(situation, condition, trial, targets, rows, list(agents))


def run_experiment(scenario: str, out: Path, trials: int = 100, seed: int = 0, jobs: int = 1,
                   transport: str = "inproc", quiet: bool = False, params: tuple = (), frame: bool = False):
    """Run every condition x trial of a scenario; append to ``out/metrics.csv``; return its path.

    ``frame=True`` returns this call's rows of metrics.csv as a pandas DataFrame instead.
    """
    sc = load_scenario(scenario)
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
    results: dict[tuple[str, int], list[list]] = {}
    started = time.perf_counter()
    bar = tqdm(total=len(tasks), desc=sc.name, unit="run", disable=quiet, dynamic_ncols=True)
    try:
        if jobs <= 1:
            for cond, i in tasks:
                results[(cond, i)] = run_trial(scenario, sc.name, cond, seed, i, transport, targets, params, agents)
                bar.update()
        else:
            with ProcessPoolExecutor(jobs) as pool:
                futs = {pool.submit(run_trial, scenario, sc.name, cond, seed, i, transport, targets, params, agents):
                        (cond, i)
                        for cond, i in tasks}
                for fut in as_completed(futs):
                    results[futs[fut]] = fut.result()
                    bar.update()
    finally:
        bar.close()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        for key in tasks:  # a fixed order, whatever order the jobs finished in
            w.writerows(results[key])
    meta_path = out / "experiment.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {"runs": []}
    meta["runs"].append({"scenario": scenario, "situation": sc.name, "trials": trials, "seed": seed, "jobs": jobs,
                         "transport": transport, "params": dict(params), "wall_time_s": round(time.perf_counter() - started, 2)})
    meta_path.write_text(json.dumps(meta, indent=1))
    if frame:
        from pcm_lib.trajectory import pandas

        return pandas().DataFrame([row for key in tasks for row in results[key]], columns=cols)
    return path
