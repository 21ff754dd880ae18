"""Time one decision of the subject in the situation 3 scene, fast vs reference planner.

Situation 3, condition 'def' (2 agents, 2 cubes, Pred on, the subject weighing
the other's field by I^m ~ [1, 12.5]), initial layout drawn with seed 0.  Both
planners run in this process on the same problem; the last lines are one JSON
object per dp: medians in ms and the speedup (reference / fast).

    .venv/bin/python benchmarks/bench_planning.py [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from pcm_lib.mind import Mind
from pcm_lib.scenario import build, draw_layout, load_scenario
from pcm_lib.planning import plan_fast, plan_reference


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--max-dp", type=int, default=4)
    args = ap.parse_args()
    sc = load_scenario("situation3")
    base = build(sc, "def")
    init = draw_layout(sc, base.scene, np.random.default_rng(0))
    rows = []
    for dp in range(1, args.max_dp + 1):
        spec = base.specs[0]
        spec = type(spec)(spec.name, spec.prefs, spec.ip, spec.im, dp, spec.pred, spec.scb)
        prob = Mind(base.scene, 0, spec, init, base.kinds).problem()
        fast = median_ms(lambda: plan_fast(prob, np.random.default_rng(0)), args.repeats)
        ref_repeats = max(5, args.repeats // (2 ** (dp - 1)))
        ref = median_ms(lambda: plan_reference(prob, np.random.default_rng(0)), ref_repeats)
        a, b = plan_fast(prob, np.random.default_rng(0)), plan_reference(prob, np.random.default_rng(0))
        agree = bool(a.move == b.move and np.allclose(a.path_fe, b.path_fe, atol=1e-9, rtol=0))
        rows.append({"dp": dp, "fast_ms_median": round(fast, 3), "reference_ms_median": round(ref, 3),
                     "speedup": round(ref / fast, 1), "paths": len(prob.moves) ** dp, "agree": agree})
        print(f"dp={dp}: fast {fast:8.2f} ms, reference {ref:9.2f} ms, x{ref / fast:6.1f}, agree={agree}",
              flush=True)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
