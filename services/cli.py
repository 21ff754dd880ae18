"""The ``pcm`` command."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from pcm_lib.scenario import ScenarioError, build, draw_layout, load_scenario
from pcm_lib.simulation import run, tick_metrics


def _layout_rng(seed: int) -> np.random.Generator:
    # the layout draw is independent of the agents' tie-breaking streams
    return np.random.default_rng(np.random.SeedSequence([seed, 0x1A70]))


def cmd_run(args: argparse.Namespace) -> int:
    try:
        sc = load_scenario(args.scenario)
        condition = args.condition or next(iter(sc.conditions))
        setup = build(sc, condition)
        initial = draw_layout(sc, setup.scene, _layout_rng(args.seed))
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    names = setup.scene.names
    agents = names[: setup.scene.n_agents]
    print(f"# {sc.name} / {condition}, seed {args.seed}, {setup.iterations} iterations, planner {args.planner}")
    head = ["tick"] + [f"{a}.{k}" for a in agents for k in ("fe", "valence", "move", "x", "y", "theta")]
    print(" ".join(f"{h:>14}" for h in head))
    rows = []

    def show(rec):
        cells = [f"{rec.tick:>14d}"]
        for i, _ in enumerate(agents):
            d = rec.decisions[i]
            x, y, th = rec.poses[i]
            cells += [f"{d.fe:14.6f}", f"{d.valence:14.6f}", f"{d.move_name:>14}", f"{x:14.4f}", f"{y:14.4f}",
                      f"{np.degrees(th):14.1f}"]
        print(" ".join(cells), flush=True)
        rows.append({"tick": rec.tick, **tick_metrics(setup, rec), "poses": rec.poses.tolist(),
                     "moves": [d.move_name for d in rec.decisions], "events": rec.events})

    start = time.perf_counter()
    run(setup, initial, args.seed, args.planner, on_tick=show)
    elapsed = time.perf_counter() - start
    print(f"# {setup.iterations} iterations in {elapsed:.2f} s")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "trajectory.json").write_text(json.dumps(
            {"scenario": sc.name, "condition": condition, "seed": args.seed, "entities": list(names),
             "initial": initial.tolist(), "ticks": rows}, indent=1))
        print(f"# wrote {out / 'trajectory.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pcm", description="Projective Consciousness Model agents")
    sub = parser.add_subparsers(dest="command", required=True)
    p_run = sub.add_parser("run", help="run one condition of a scenario and print each iteration")
    p_run.add_argument("scenario", help="situation1..situation4 or a scenario TOML file")
    p_run.add_argument("--condition", help="condition name (default: the scenario's first)")
    p_run.add_argument("--seed", type=int, default=0)
    p_run.add_argument("--out", help="directory to write trajectory.json")
    p_run.add_argument("--planner", choices=["fast", "reference"], default="fast")
    p_run.set_defaults(func=cmd_run)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
