"""``pcm experiment``, ``pcm reproduce``, ``pcm report`` and ``pcm sweep``: trials over conditions, the
paper's four situations, statistics and figures, and designs over model parameters (services/science)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from ..runtime.deployment import load_simulated
from .common import COUNT, NATURAL, check_out, extra_present, model_params


def cmd_experiment(args: argparse.Namespace) -> int:
    from ..science.analysis import rebuild
    from ..science.experiment import MECHANISM_TRIALS, run_experiment

    try:
        load_simulated(args.scenario)
        params = model_params(args.param)
        check_out(Path(args.out))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    start = time.perf_counter()
    run_experiment(args.scenario, out, args.trials, args.seed, args.jobs, args.transport, params=params,
                   mechanism_trials=_probes(args, MECHANISM_TRIALS))
    stats = rebuild(out)
    _print_summary(stats)
    print(f"# {time.perf_counter() - start:.1f} s; metrics.csv, stats.json, figures/ and report.md in {out}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..science.analysis import rebuild
    from ..science.experiment import MECHANISM_TRIALS, run_experiment
    from pcm_lib.scenario import PAPER_SITUATIONS

    out = Path(args.out)
    try:
        params = model_params(args.param)
        check_out(out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    for sit in PAPER_SITUATIONS:
        run_experiment(sit, out / sit, args.trials, args.seed, args.jobs, args.transport, params=params,
                       mechanism_trials=_probes(args, MECHANISM_TRIALS))
    from ..science.guide import reading_guide

    stats = rebuild(out)
    guide = reading_guide(stats)
    write_combined_report(out, stats, time.perf_counter() - start, guide)
    _print_summary(stats)
    print("\n".join(f"# {line}" if line else "#" for line in guide[:-1]))
    print(f"# {time.perf_counter() - start:.1f} s; report in {out / 'report.md'}")
    return 0


def _probes(args: argparse.Namespace, default: int) -> int:
    """Trials per condition to probe: --mechanism-trials, else the experiment's default."""
    return default if args.mechanism_trials is None else args.mechanism_trials


def write_combined_report(out: Path, stats: list[dict], seconds: float | None = None,
                          guide: list[str] | None = None) -> list[dict]:
    """report.md and stats.json of a reproduction: the count of agreeing effects, ``guide`` (by default
    ``reading_guide`` of the stats), then each situation's section."""
    from ..science.guide import reading_guide

    sections = [(out / s["situation"] / "report.md").read_text() for s in stats]
    ok = sum(c["agree"] for s in stats for c in s["paper_comparison"])
    total = sum(len(s["paper_comparison"]) for s in stats)
    head = ["# Reproduction of Rudrauf et al. (2021), situations 1-4", "",
            f"{ok} of {total} effects reported by the paper agree in sign with p < 0.001 (paper |t| > 10) "
            "or p < 0.05 (weaker effects)." + (f" Wall time {seconds:.0f} s." if seconds else ""), "",
            *(reading_guide(stats) if guide is None else guide)]
    text = "\n".join(head) + "\n" + "\n".join(
        sec.replace("](figures/", f"]({s['situation']}/figures/") for sec, s in zip(sections, stats))
    (out / "report.md").write_text(text)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    return stats


def _print_summary(stats: list[dict]) -> None:
    for s in stats:
        for c in s["paper_comparison"]:
            name = c["metric"] + (f" {c['target']}" if c["target"] else "")
            print(f"{s['situation']:>11} {name:<15} paper t={c['paper']['t']:+8.2f}  ours t={c['ours']['t']:+8.2f} "
                  f"(df {c['ours']['df']}, p={c['ours']['p']:.2g})  {'agree' if c['agree'] else 'DISAGREE'}")


def cmd_report(args: argparse.Namespace) -> int:
    from ..science.analysis import rebuild

    out = Path(args.directory)
    try:
        stats = rebuild(out)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if len(stats) > 1 or not (out / "metrics.csv").exists():
        write_combined_report(out, stats)
    _print_summary(stats)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    if not extra_present("cluster", "pcm sweep"):
        return 2
    from ..science.sweep import main

    return main(args)


def _experiment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=COUNT, default=100, help="trials per condition (the paper: 100)")
    p.add_argument("--seed", type=NATURAL, default=0,
                   help="the experiment's seed: trial i runs with a seed drawn from (seed, i), its layout shared by "
                        "every condition")
    p.add_argument("--jobs", type=COUNT, default=os.cpu_count() or 1,
                   help="trials run at once, each in its own process (default: one per core, here %(default)s)")
    p.add_argument("--transport", choices=["direct", "inproc", "zenoh"], default="direct",
                   help="direct: the pure loop (fastest); inproc / zenoh: the services on a bus (same metrics)")
    p.add_argument("--out", required=True, help="directory for metrics.csv, stats.json, figures/ and report.md")
    p.add_argument("--param", action="append", metavar="KEY=VALUE",
                   help="override a model parameter, a ModelParams field (repeatable)")
    p.add_argument("--mechanism-trials", type=NATURAL, metavar="N",
                   help="trials per condition whose decisions are probed into mechanisms.csv "
                        "(default 30, at most --trials; 0: no probes)")


def add_experiment(sub: argparse._SubParsersAction) -> None:
    """``pcm experiment``."""
    e = sub.add_parser("experiment", help="every condition of a scenario for N trials, then statistics")
    e.add_argument("scenario", help="situation1..situation4, crowd, or a scenario TOML file")
    _experiment_args(e)
    e.set_defaults(func=cmd_experiment)


def add_reproduce(sub: argparse._SubParsersAction) -> None:
    """``pcm reproduce``."""
    r = sub.add_parser("reproduce", help="the paper's four situations, their statistics, figures and report")
    _experiment_args(r)
    r.set_defaults(func=cmd_reproduce)


def add_report(sub: argparse._SubParsersAction) -> None:
    """``pcm report``."""
    rp = sub.add_parser("report", help="rebuild stats.json, figures and report.md from metrics.csv")
    rp.add_argument("directory", help="the --out of a pcm experiment or pcm reproduce")
    rp.set_defaults(func=cmd_report)


def add_sweep(sub: argparse._SubParsersAction) -> None:
    """``pcm sweep``: parameter sweeps on Dask (services/science/sweep.py, docs/sweeps.md)."""
    sw = sub.add_parser("sweep", help="a grid or SALib design over model parameters, each point an experiment, "
                                      "on a Dask cluster (the cluster extra); --analyse DIR: sensitivity and heat maps")
    sw.add_argument("spec", nargs="?", help="the sweep's spec (TOML, docs/sweeps.md)")
    sw.add_argument("--out", help="the sweep's folder (rerun with the same one to resume)")
    sw.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:8786 (default: a local cluster)")
    sw.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    sw.add_argument("--analyse", metavar="DIR", help="analyse a sweep's results instead of running one")
    sw.set_defaults(func=cmd_sweep)
