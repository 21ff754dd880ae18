"""The reference planner: Algorithm 6 walked node by node, as the paper wrote it.

ExploreActions visits each imagined state, predicts the others one candidate
move at a time (Algorithm 5), and accumulates FE along the branch; BestBranch
is the lowest mean FE.  It shares the model's equations with the fast planner
but none of its batching, and is the oracle the fast planner is tested against.
"""

from __future__ import annotations

import numpy as np

from .problem import (Plan, PlanningProblem, Tree, candidate_poses, first_min, make_plan, other_cost, subject_cost,
                      world_of)


def _moved(prob: PlanningProblem, agents: np.ndarray, mover: int, move: int, depth: int) -> np.ndarray:
    state = agents.copy()
    state[mover] = candidate_poses(prob, mover, world_of(prob, mover, agents[None]), depth)[0, move]
    return state


def _predict(prob: PlanningProblem, agents: np.ndarray, depth: int) -> tuple[np.ndarray, np.ndarray]:
    """The state after the others' predicted moves at ``depth``, and each agent's predicted move (A,) (-1: the subject)."""
    out = agents.copy()
    picked = np.full(len(agents), -1)
    for a in prob.others:
        costs = []
        for m in range(len(prob.moves)):
            trial = _moved(prob, agents, a, m, depth)
            costs.append(float(other_cost(prob, a, trial[None])[0]))
        best = int(first_min(np.array(costs), prob.scene.params.tie_tolerance))
        out[a] = _moved(prob, agents, a, best, depth)[a]
        picked[a] = best
    return out, picked


def plan_reference(prob: PlanningProblem, rng: np.random.Generator) -> Plan:
    s, dp, a = prob.subject, prob.dp, prob.scene.n_agents
    leaves: list[float] = []
    states: list[list[np.ndarray]] = [[] for _ in range(dp)]  # the tree, level by level (``Tree``)
    costs: list[list[float]] = [[] for _ in range(dp)]
    predicted: list[list[np.ndarray]] = [[] for _ in range(dp)]

    def explore(agents: np.ndarray, depth: int, fe: float) -> None:
        picked = np.full(a, -1)
        if prob.pred:
            agents, picked = _predict(prob, agents, depth)
        predicted[depth - 1].append(picked)
        for m in range(len(prob.moves)):
            child = _moved(prob, agents, s, m, depth)
            cost = float(subject_cost(prob, child[None])[0])
            states[depth - 1].append(child)
            costs[depth - 1].append(cost)
            total = fe + cost / dp
            if depth == dp:
                leaves.append(total)
            else:
                explore(child, depth + 1, total)

    explore(prob.poses[:a].copy(), 1, 0.0)
    frame = np.concatenate([np.stack(level) for level in states]).reshape(-1, 3)
    sizes = np.cumsum([0] + [len(level) * a for level in states])
    ids = [np.arange(sizes[k], sizes[k + 1]).reshape(-1, a) for k in range(dp)]
    tree = Tree(frame, ids, [np.array(c) for c in costs], [np.stack(p) for p in predicted])
    return make_plan(np.array(leaves), len(prob.moves), dp, rng, prob.scene.params.tie_tolerance, tree)
