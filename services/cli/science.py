"""``pcm experiment``, ``pcm reproduce``, ``pcm report`` and ``pcm sweep``: trials over conditions, the
paper's four situations, statistics and figures, and designs over model parameters (services/science)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from ..runtime.deployment import load_simulated

from ..runtime.node import parse_params
from .common import COUNT, NATURAL, check_out


def cmd_experiment(args: argparse.Namespace) -> int:
    from ..science.analysis import rebuild
    from ..science.experiment import MECHANISM_TRIALS, run_experiment

    try:
        load_simulated(args.scenario)
        params = parse_params(args.param)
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
        params = parse_params(args.param)
        check_out(out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    for sit in PAPER_SITUATIONS:
        run_experiment(sit, out / sit, args.trials, args.seed, args.jobs, args.transport, params=params,
                       mechanism_trials=_probes(args, MECHANISM_TRIALS))
    stats = write_combined_report(out, rebuild(out), time.perf_counter() - start)
    _print_summary(stats)
    print(f"# {time.perf_counter() - start:.1f} s; report in {out / 'report.md'}")
    return 0


def _probes(args: argparse.Namespace, default: int) -> int:
    """Trials per condition to probe: --mechanism-trials, else the experiment's default."""
    return default if args.mechanism_trials is None else args.mechanism_trials


def write_combined_report(out: Path, stats: list[dict], seconds: float | None = None) -> list[dict]:
    sections = [(out / s["situation"] / "report.md").read_text() for s in stats]
    ok = sum(c["agree"] for s in stats for c in s["paper_comparison"])
    total = sum(len(s["paper_comparison"]) for s in stats)
    head = ["# Reproduction of Rudrauf et al. (2021), situations 1-4", "",
            f"{ok} of {total} effects reported by the paper agree in sign with p < 0.001 (paper |t| > 10) "
            "or p < 0.05 (weaker effects)." + (f" Wall time {seconds:.0f} s." if seconds else ""), "",
            *reading_guide(stats)]
    text = "\n".join(head) + "\n" + "\n".join(
        sec.replace("](figures/", f"]({s['situation']}/figures/") for sec, s in zip(sections, stats))
    (out / "report.md").write_text(text)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    return stats


MECHANISM_TARGET = 0.2  # share of the subject's decisions a manipulated mechanism should change


def reading_guide(stats: list[dict]) -> list[str]:
    """What the agreement count does not say, from the same stats: sizes, contrasts, mechanisms, choices."""
    from pcm_lib.params import ModelParams

    ratios = [c["ratio"] for s in stats for c in s["paper_comparison"] if c.get("ratio") is not None]
    pairs = [c for s in stats for c in s.get("pairwise", []) if c["agree"] is not None]
    lines = ["Read with it:", ""]
    if ratios:
        inside = sum(0.5 <= r <= 2.0 for r in ratios)
        lines.append(f"- Sizes: ours / paper |t| has median {statistics.median(ratios):.2f} (range {min(ratios):.2f}-"
                     f"{max(ratios):.2f}); {inside} of {len(ratios)} lie within 0.5-2.")
    if pairs:
        tally: dict[str, list[bool]] = {}
        for s in stats:
            for c in s.get("pairwise", []):
                if c["agree"] is not None:
                    tally.setdefault(f"{s['situation']} {c['pair'][0]} -> {c['pair'][1]}", []).append(c["agree"])
        failing = [f"{k} ({sum(v)} of {len(v)})" for k, v in tally.items() if not all(v)]
        lines.append(f"- Adjacent conditions: {sum(c['agree'] for c in pairs)} of {len(pairs)} contrasts agree with "
                     f"the paper's direction at p < 0.01" + (f"; pairs where some do not: {', '.join(failing)}."
                                                             if failing else "."))
    probes = [(s["situation"], m["condition"], r["mechanism"], r["moving"]["share"]) for s in stats
              for m in s.get("mechanisms", []) for r in m["shares"] if r.get("moving", {}).get("share") is not None]
    if probes:
        reach = sum(x >= MECHANISM_TARGET for *_, x in probes)
        names = list(dict.fromkeys(p[2] for p in probes))
        rows = list(dict.fromkeys((p[0], p[1]) for p in probes))
        cell = {(p[0], p[1], p[2]): p[3] for p in probes}
        lines += [f"- Mechanisms: {reach} of {len(probes)} probes change at least {MECHANISM_TARGET:.0%} of the "
                  f"subject's decisions while it moves when the mechanism alone is removed (share per condition; "
                  f"bold: at least {MECHANISM_TARGET:.0%}; '-': the decision does not use it):", "",
                  "  | situation | condition | " + " | ".join(names) + " |",
                  "  " + "| --- " * (2 + len(names)) + "|"]
        for sit, cond in rows:
            xs = [cell.get((sit, cond, n)) for n in names]
            lines.append(f"  | {sit} | {cond} | " + " | ".join(
                "-" if x is None else (f"**{x:.2f}**" if x >= MECHANISM_TARGET else f"{x:.2f}") for x in xs) + " |")
        lines.append("")
    vmax = [q["max"] for s in stats for m in s.get("mechanisms", []) for q in m["valence"].values() if q.get("n")]
    cmax = [q["q95"] for s in stats for m in s.get("mechanisms", []) for n, q in m["certainty_mutual"].items()
            if q.get("n") and not n.startswith("agent")]
    if vmax and cmax:
        lines.append(f"- Emotion reading: the largest valence any agent expressed is {max(vmax):.2f}; the 95th "
                     f"percentile of the certainty c_{{s,o,e}} about an object while the two agents see each other is "
                     f"at most {max(cmax):.3f}, and the reading of the other's emotion is weighted by it.")
    def marked(word: str) -> list[str]:
        return [f"{k} = {getattr(ModelParams(), k)}" for k, f in ModelParams.model_fields.items()
                if word in (f.description or "")]

    overrides = {k: v for s in stats for k, v in (s.get("params") or {}).items()}
    lines.append(f"- Defaults chosen because they made the paper's signs agree (docs/situations.md, 'Calibration'): "
                 f"{', '.join(marked('calibrated')) or 'none'}; chosen in feasibility runs by whether the dp effect "
                 f"appeared (docs/model.md): {', '.join(marked('feasibility')) or 'none'}"
                 + (f"; this run overrides {overrides}." if overrides else "."))
    return lines + [""]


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
    from ..science.sweep import main

    return main(args)


def _experiment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=COUNT, default=100)
    p.add_argument("--seed", type=NATURAL, default=0)
    p.add_argument("--jobs", type=COUNT, default=os.cpu_count() or 1)
    p.add_argument("--transport", choices=["direct", "inproc", "zenoh"], default="direct",
                   help="direct: the pure loop (fastest); inproc / zenoh: the services on a bus (same metrics)")
    p.add_argument("--out", required=True)
    p.add_argument("--param", action="append", metavar="KEY=VALUE", help="override a model parameter (repeatable)")
    p.add_argument("--mechanism-trials", type=NATURAL, metavar="N",
                   help="trials per condition whose decisions are probed into mechanisms.csv "
                        "(default 30, at most --trials; 0: no probes)")


def add_experiment(sub: argparse._SubParsersAction) -> None:
    """``pcm experiment``."""
    e = sub.add_parser("experiment", help="every condition of a scenario for N trials, then statistics")
    e.add_argument("scenario")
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
    rp.add_argument("directory")
    rp.set_defaults(func=cmd_report)


def add_sweep(sub: argparse._SubParsersAction) -> None:
    """``pcm sweep``: parameter sweeps on Dask (services/science/sweep.py, docs/sweeps.md)."""
    sw = sub.add_parser("sweep", help="a grid or SALib design over model parameters, each point an experiment, "
                                      "on a Dask cluster; --analyse DIR: sensitivity and heat maps")
    sw.add_argument("spec", nargs="?", help="the sweep's spec (TOML, docs/sweeps.md)")
    sw.add_argument("--out", help="the sweep's folder (rerun with the same one to resume)")
    sw.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:8786 (default: a local cluster)")
    sw.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    sw.add_argument("--analyse", metavar="DIR", help="analyse a sweep's results instead of running one")
    sw.set_defaults(func=cmd_sweep)
