"""Time one decision of the subject, fast vs reference planner.

Default: the situation 3 scene, condition 'def' (2 agents, 2 cubes, Pred on,
the subject weighing the other's field by I^m ~ [1, 12.5]), initial layout
drawn with seed 0, for dp = 1 .. --max-dp.  The last lines are one JSON object
per dp: medians in ms and the speedup (reference / fast).

``--agents 2,4,8,16``: a crowd scene per number of agents instead (``crowd_problem``):
the others stand around a cube they like, close enough to one another that
their imagined moves can collide; the subject at dp (--dp, default 3) with
Pred and an I^m row weighing every agent's perspective equally (ToM over
all), the others predicted as first-order agents.  One JSON object per count:
the fast planner's median (wall clock, and this process's CPU time, which other
loads on the machine disturb less), the reference's time (one decision;
--ref-max-agents bounds where it is run) and whether both give the same plan.

    .venv/bin/python benchmarks/bench_planning.py [--repeats N] [--max-dp D]
    .venv/bin/python benchmarks/bench_planning.py --agents 2,4,8,16 [--dp 3] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from pcm_lib.bodies import cozmo_body, cube_body
from pcm_lib.influence import normalise_rows
from pcm_lib.mind import Mind
from pcm_lib.moves import MoveSet
from pcm_lib.params import ModelParams
from pcm_lib.perspective import Scene
from pcm_lib.planning import PlanningProblem, plan_fast, plan_reference
from pcm_lib.scenario import build, draw_layout, load_scenario


def median_ms(fn, repeats: int, clock=time.perf_counter) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append(clock() - t)
    return statistics.median(times) * 1e3


def fresh_fast(prob: PlanningProblem):
    """One decision as a new tick meets it: the scene's geometry memo (of repeated trees) emptied first."""
    prob.scene.geometry_memo.clear()
    return plan_fast(prob, np.random.default_rng(0))


def crowd_problem(n_agents: int, dp: int, seed: int = 0) -> PlanningProblem:
    """The subject (agent 0) facing its liked cube 2; the others in rings around cube 1, which they like.

    Neighbours in a ring are about 0.135 m apart (footprints touch at 0.117 m),
    so every imagined step towards the cube or a neighbour can be blocked.
    """
    rng = np.random.default_rng(seed)
    params = ModelParams()
    robot, cube = cozmo_body(), cube_body()
    names = tuple(f"agent{i + 1}" for i in range(n_agents)) + ("cube1", "cube2")
    scene = Scene(names, (robot,) * n_agents + (cube, cube), n_agents, params)
    e = scene.n_entities
    poses = np.zeros((e, 3))
    cube1 = np.array([0.0, 0.45])
    poses[n_agents, :2] = cube1
    poses[n_agents + 1, :2] = (0.3, 0.0)  # cube 2
    placed, ring = 0, 0
    while placed < n_agents - 1:  # rings around cube 1, filled from its far side alternately left and right
        radius = 0.2 + 0.14 * ring
        step = 2 * np.arcsin(0.0675 / radius)  # neighbours 0.135 m apart
        for j in range(min(int(2 * np.pi / step), n_agents - 1 - placed)):
            ang = np.pi / 2 + (-1) ** j * ((j + 1) // 2) * step + (ring % 2) * step / 2
            xy = cube1 + radius * np.array([np.cos(ang), np.sin(ang)]) + rng.uniform(-0.005, 0.005, 2)
            face = np.arctan2(*(cube1 - xy)[::-1]) + rng.uniform(-0.3, 0.3)
            poses[1 + placed] = (*xy, face)
            placed += 1
        ring += 1
    poses[0] = (0.0, 0.0, rng.uniform(-0.2, 0.2))
    attributed = np.repeat(poses[None], n_agents, axis=0)
    prefs = np.full((n_agents, e), 0.5)
    prefs[0, n_agents:] = (0.3, 0.9)
    prefs[1:, n_agents] = 0.9
    im = np.eye(n_agents)
    im[0] = 1.0  # the subject weighs every perspective equally
    return PlanningProblem(scene, 0, poses, attributed, prefs, normalise_rows(im), dp, True, False,
                           MoveSet.from_params(params))


def agree(a, b) -> bool:
    return bool(a.move == b.move and np.allclose(a.path_fe, b.path_fe, atol=1e-9, rtol=0))


def bench_agents(counts: list[int], dp: int, repeats: int, ref_max: int) -> None:
    rows = []
    for n in counts:
        prob = crowd_problem(n, dp)
        fast = median_ms(lambda: fresh_fast(prob), repeats)
        cpu = median_ms(lambda: fresh_fast(prob), repeats, time.process_time)
        again = median_ms(lambda: plan_fast(prob, np.random.default_rng(0)), repeats)
        row = {"agents": n, "dp": dp, "fast_ms_median": round(fast, 3), "fast_cpu_ms_median": round(cpu, 3),
               "fast_repeated_tree_ms_median": round(again, 3), "repeats": repeats}
        if n <= ref_max:
            t = time.perf_counter()
            ref = plan_reference(prob, np.random.default_rng(0))
            row["reference_ms"] = round((time.perf_counter() - t) * 1e3, 1)
            row["agree"] = agree(plan_fast(prob, np.random.default_rng(0)), ref)
        rows.append(row)
        print(f"agents={n}: fast {fast:8.2f} ms" + (f", reference {row['reference_ms']:9.1f} ms, agree="
                                                     f"{row['agree']}" if "agree" in row else ""), flush=True)
    for r in rows:
        print(json.dumps(r))


def bench_situation3(max_dp: int, repeats: int) -> None:
    sc = load_scenario("situation3")
    base = build(sc, "def")
    init = draw_layout(sc, base.scene, np.random.default_rng(0))
    rows = []
    for dp in range(1, max_dp + 1):
        spec = base.specs[0]
        spec = type(spec)(spec.name, spec.prefs, spec.ip, spec.im, dp, spec.pred, spec.scb)
        prob = Mind(base.scene, 0, spec, init, base.kinds).problem()
        fast = median_ms(lambda: fresh_fast(prob), repeats)
        ref_repeats = max(5, repeats // (2 ** (dp - 1)))
        ref = median_ms(lambda: plan_reference(prob, np.random.default_rng(0)), ref_repeats)
        ok = agree(plan_fast(prob, np.random.default_rng(0)), plan_reference(prob, np.random.default_rng(0)))
        rows.append({"dp": dp, "fast_ms_median": round(fast, 3), "reference_ms_median": round(ref, 3),
                     "speedup": round(ref / fast, 1), "paths": len(prob.moves) ** dp, "agree": ok})
        print(f"dp={dp}: fast {fast:8.2f} ms, reference {ref:9.2f} ms, x{ref / fast:6.1f}, agree={ok}",
              flush=True)
    for r in rows:
        print(json.dumps(r))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--max-dp", type=int, default=4)
    ap.add_argument("--agents", help="comma-separated agent counts: the crowd scene instead of situation 3")
    ap.add_argument("--dp", type=int, default=3, help="with --agents: the subject's depth")
    ap.add_argument("--ref-max-agents", type=int, default=16, help="with --agents: run the reference up to this count")
    args = ap.parse_args()
    if args.agents:
        try:
            counts = [int(x) for x in args.agents.split(",")]
        except ValueError:
            ap.error(f"--agents: expected comma-separated integers, got {args.agents!r}")
        if any(c < 2 for c in counts):
            ap.error("--agents: every count must be at least 2")
        bench_agents(counts, args.dp, args.repeats, args.ref_max_agents)
    else:
        bench_situation3(args.max_dp, args.repeats)


if __name__ == "__main__":
    main()
