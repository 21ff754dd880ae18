"""Trials per second per core of each situation, and the share of a tick spent planning.

Each situation runs a few trials of each condition, one after the other in this
process (one core), on the path ``pcm experiment`` uses (``--transport direct``
by default; ``inproc`` runs the services on the in-process bus).  The planner of
every mind is timed as it runs, so the planning share is a ratio within one run:
planning time / trial time, both wall clock and CPU time of this process (the
CPU share is less sensitive to other processes on the machine).  The last lines
are one JSON object per situation: median seconds per trial, trials/s per core,
planning share.

    .venv/bin/python benchmarks/bench_experiment.py [--trials N] [--transport direct|inproc]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from pcm_lib import mind as mind_module
from pcm_lib.scenario import BUILTIN, condition_order, load_scenario
from services.science.experiment import run_trial

_spent = {"wall": 0.0, "cpu": 0.0}


def _timed(planner):
    def plan(prob, rng):
        w, c = time.perf_counter(), time.process_time()
        try:
            return planner(prob, rng)
        finally:
            _spent["wall"] += time.perf_counter() - w
            _spent["cpu"] += time.process_time() - c
    return plan


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=3, help="trials of each condition")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transport", choices=["direct", "inproc"], default="direct")
    ap.add_argument("--situations", nargs="*", default=list(BUILTIN))
    args = ap.parse_args()
    mind_module.plan_fast = _timed(mind_module.plan_fast)  # read by Mind.__init__
    rows = []
    for sit in args.situations:
        sc = load_scenario(sit)
        run_trial(sit, sc.name, condition_order(sc)[0], args.seed, 10_000, args.transport, list(sc.targets))  # warm-up
        walls, cpus = [], []
        _spent.update(wall=0.0, cpu=0.0)
        for i in range(args.trials):
            for cond in condition_order(sc):
                w, c = time.perf_counter(), time.process_time()
                run_trial(sit, sc.name, cond, args.seed, i, args.transport, list(sc.targets))
                walls.append(time.perf_counter() - w)
                cpus.append(time.process_time() - c)
        row = {"situation": sc.name, "transport": args.transport, "trials": len(walls),
               "iterations": sc.iterations, "s_per_trial_median": round(statistics.median(walls), 4),
               "cpu_s_per_trial_median": round(statistics.median(cpus), 4),
               "trials_per_s_per_core": round(len(walls) / sum(cpus), 3),
               "planning_share_wall": round(_spent["wall"] / sum(walls), 3),
               "planning_share_cpu": round(_spent["cpu"] / sum(cpus), 3)}
        rows.append(row)
        print(f"{sc.name}: {row['s_per_trial_median']:.3f} s/trial, {row['trials_per_s_per_core']:.2f} trials/s/core, "
              f"planning {100 * row['planning_share_cpu']:.0f} % of a tick (CPU)", flush=True)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
