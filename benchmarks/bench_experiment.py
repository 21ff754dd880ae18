"""Trials per second per core of each situation, and the share of a tick spent planning.

Each situation runs a few trials of each condition, one after the other in this
process (one core), on the path ``pcm experiment`` uses (``--transport direct``
by default; ``inproc`` runs the services on the in-process bus).  The planner of
every mind is timed as it runs, so the planning share is a ratio within one run:
planning time / trial time, both wall clock and CPU time of this process (the
CPU share is less sensitive to other processes on the machine).  The rest of a
tick is timed the same way, part by part (CPU shares, ``other_cpu``): the
appraisal of the current state (``Mind._appraise``: C_s, the own field, mu and
the emotions), inference (``Mind.infer``, whose sigmas leave gamma and sigma of
their placements in the mind's ``FieldMemo`` for C_s's batch), the beliefs' correction
(``Beliefs.update``), and, on the in-process loop, the world's sightings and
moves; what remains is the loop, the metrics and the rest of ``Mind.step``.
The last lines are one JSON object per situation: median seconds per trial,
trials/s per core, planning share (of the situation's trials, and of each
condition's: a dp-1 plan is cheap, so its tick is mostly the rest), the other
parts' shares.

``--steady`` measures ticks alone: every condition is warmed up (its setup,
built once per process, is then out of the timed trials), and the planning
share comes from a pass where only the planner is timed; the parts' shares come
from a second pass over the same trials (``other_cpu``, with that pass's own
planning share in ``planning_share_cpu_with_parts``), so that their timers'
cost (two clock reads per call, a few microseconds a tick) does not enter the
planning share.  Without it: one warm-up trial of the first condition and one
pass, every part timed.

    .venv/bin/python benchmarks/bench_experiment.py [--trials N] [--transport direct|inproc] [--steady]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from pcm_lib import mind as mind_module
from pcm_lib import simulation
from pcm_lib.beliefs import Beliefs
from pcm_lib.scenario import BUILTIN, condition_order, load_scenario
from pcm_lib.world import World
from services.science.experiment import run_trial

_spent = {"wall": 0.0, "cpu": 0.0}
#: The parts of a tick outside the planner that are timed: name -> (owner, attribute).
_PARTS = {"appraisal": (mind_module.Mind, "_appraise"), "inference": (mind_module.Mind, "infer"),
          "beliefs": (Beliefs, "update"), "sightings": (simulation, "sightings"), "world": (World, "apply_move")}
_other = dict.fromkeys(_PARTS, 0.0)


def _timed_part(name: str, fn):
    def part(*args, **kwargs):
        c = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            _other[name] += time.process_time() - c
    return part


def _timed(planner):
    def plan(prob, rng):
        w, c = time.perf_counter(), time.process_time()
        try:
            return planner(prob, rng)
        finally:
            _spent["wall"] += time.perf_counter() - w
            _spent["cpu"] += time.process_time() - c
    return plan


#: Per condition of the last pass: [planning CPU seconds, trial CPU seconds].
_by_condition: dict[str, list[float]] = {}


def _pass(sit: str, sc, args) -> tuple[list[float], list[float]]:
    """Every condition x ``args.trials`` trials of a situation: wall and CPU seconds of each."""
    walls, cpus = [], []
    _spent.update(wall=0.0, cpu=0.0)
    _other.update(dict.fromkeys(_PARTS, 0.0))
    _by_condition.clear()
    for i in range(args.trials):
        for cond in condition_order(sc):
            planned = _spent["cpu"]
            w, c = time.perf_counter(), time.process_time()
            run_trial(sit, sc.name, cond, args.seed, i, args.transport, list(sc.targets))
            walls.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
            acc = _by_condition.setdefault(cond, [0.0, 0.0])
            acc[0] += _spent["cpu"] - planned
            acc[1] += cpus[-1]
    return walls, cpus


def _time_parts(on: bool, plain: dict, timed: dict) -> None:
    for name, (owner, attr) in _PARTS.items():
        setattr(owner, attr, (timed if on else plain)[name])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=3, help="trials of each condition")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--transport", choices=["direct", "inproc"], default="direct")
    ap.add_argument("--situations", nargs="*", default=list(BUILTIN))
    ap.add_argument("--steady", action="store_true",
                    help="warm up every condition, and time the parts in a second pass (see the docstring)")
    args = ap.parse_args()
    mind_module.plan_fast = _timed(mind_module.plan_fast)  # read by Mind.__init__
    plain = {name: getattr(owner, attr) for name, (owner, attr) in _PARTS.items()}
    timed = {name: _timed_part(name, plain[name]) for name in _PARTS}
    rows = []
    for sit in args.situations:
        sc = load_scenario(sit)
        for cond in condition_order(sc) if args.steady else condition_order(sc)[:1]:  # warm-up
            run_trial(sit, sc.name, cond, args.seed, 10_000, args.transport, list(sc.targets))
        _time_parts(not args.steady, plain, timed)
        walls, cpus = _pass(sit, sc, args)
        planning = {k: _spent[k] for k in _spent}
        row = {"situation": sc.name, "transport": args.transport, "trials": len(walls),
               "iterations": sc.iterations, "s_per_trial_median": round(statistics.median(walls), 4),
               "cpu_s_per_trial_median": round(statistics.median(cpus), 4),
               "trials_per_s_per_core": round(len(walls) / sum(cpus), 3),
               "planning_share_wall": round(planning["wall"] / sum(walls), 3),
               "planning_share_cpu": round(planning["cpu"] / sum(cpus), 3),
               "planning_share_cpu_by_condition": {k: round(p / c, 3) for k, (p, c) in _by_condition.items()}}
        if args.steady:  # the parts, in a pass of their own
            _time_parts(True, plain, timed)
            cpus = _pass(sit, sc, args)[1]
            row["planning_share_cpu_with_parts"] = round(_spent["cpu"] / sum(cpus), 3)
        with_parts = row.get("planning_share_cpu_with_parts", row["planning_share_cpu"])
        row["other_cpu"] = {k: round(v / sum(cpus), 3) for k, v in _other.items()}
        row["other_cpu"]["rest"] = round(1.0 - with_parts - sum(row["other_cpu"].values()), 3)
        rows.append(row)
        print(f"{sc.name}: {row['s_per_trial_median']:.3f} s/trial, {row['trials_per_s_per_core']:.2f} trials/s/core, "
              f"planning {100 * row['planning_share_cpu']:.0f} % of a tick (CPU)", flush=True)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
