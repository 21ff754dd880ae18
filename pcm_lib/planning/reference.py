"""The reference planner: Algorithm 6 walked node by node, as the paper wrote it.

ExploreActions visits each imagined state, predicts the others one candidate
move at a time (Algorithm 5), and accumulates FE along the branch; BestBranch
is the lowest mean FE.  It shares the model's equations with the fast planner
but none of its batching, and is the oracle the fast planner is tested against.
"""

from __future__ import annotations

import numpy as np

from .problem import Plan, PlanningProblem, candidate_poses, first_min, make_plan, other_cost, subject_cost, world_of


def _moved(prob: PlanningProblem, agents: np.ndarray, mover: int, move: int) -> np.ndarray:
    state = agents.copy()
    state[mover] = candidate_poses(prob, mover, world_of(prob, mover, agents[None]))[0, move]
    return state


def _predict(prob: PlanningProblem, agents: np.ndarray) -> np.ndarray:
    out = agents.copy()
    for a in prob.others:
        costs = []
        for m in range(len(prob.moves)):
            trial = _moved(prob, agents, a, m)
            costs.append(float(other_cost(prob, a, trial[None])[0]))
        best = int(first_min(np.array(costs), prob.scene.params.tie_tolerance))
        out[a] = _moved(prob, agents, a, best)[a]
    return out


def plan_reference(prob: PlanningProblem, rng: np.random.Generator) -> Plan:
    s, dp = prob.subject, prob.dp
    leaves: list[float] = []

    def explore(agents: np.ndarray, depth: int, fe: float) -> None:
        if prob.pred:
            agents = _predict(prob, agents)
        for m in range(len(prob.moves)):
            child = _moved(prob, agents, s, m)
            total = fe + float(subject_cost(prob, child[None])[0]) / dp
            if depth == dp:
                leaves.append(total)
            else:
                explore(child, depth + 1, total)

    explore(prob.poses[: prob.scene.n_agents].copy(), 1, 0.0)
    return make_plan(np.array(leaves), len(prob.moves), dp, rng, prob.scene.params.tie_tolerance)
