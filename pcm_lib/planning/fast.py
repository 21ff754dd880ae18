"""The fast planner: every node of a tree level evaluated in one batch.

Same semantics as ``reference.plan_reference`` (Algorithm 6 with Algorithm 5's
prediction at every imagined step); a level of N nodes becomes one (N * M)
batch of imagined fields, so the cost of depth dp is a handful of numpy calls
per level instead of M^dp Python-level node visits.
"""

from __future__ import annotations

import numpy as np

from .problem import Plan, PlanningProblem, candidate_poses, first_min, make_plan, other_cost, subject_cost, world_of


def _expand(agents: np.ndarray, mover: int, cand: np.ndarray) -> np.ndarray:
    """States (N, A, 3) x mover's candidates (N, M, 3) -> children (N, M, A, 3)."""
    n, m = cand.shape[:2]
    children = np.repeat(agents[:, None], m, axis=1)
    children[:, :, mover] = cand
    return children


def predict_others(prob: PlanningProblem, agents: np.ndarray) -> np.ndarray:
    """Every other agent's predicted next pose in each state (Algorithm 5), (N, A, 3)."""
    out = agents.copy()
    tol = prob.scene.params.tie_tolerance
    for a in prob.others:
        cand = candidate_poses(prob, a, world_of(prob, a, agents))
        n, m = cand.shape[:2]
        trial = _expand(agents, a, cand).reshape(n * m, *agents.shape[1:])
        cost = other_cost(prob, a, trial).reshape(n, m)
        out[:, a] = cand[np.arange(n), first_min(cost, tol)]
    return out


def plan_fast(prob: PlanningProblem, rng: np.random.Generator) -> Plan:
    """FE(path) = sum_k (1/dp) C_s(m^k, X^k) for every path, level by level."""
    s, dp = prob.subject, prob.dp
    agents = prob.poses[None, : prob.scene.n_agents].copy()
    fe = np.zeros(1)
    for _ in range(dp):
        if prob.pred:
            agents = predict_others(prob, agents)
        cand = candidate_poses(prob, s, world_of(prob, s, agents))
        n, m = cand.shape[:2]
        agents = _expand(agents, s, cand).reshape(n * m, *agents.shape[1:])
        fe = np.repeat(fe, m) + subject_cost(prob, agents) / dp
    return make_plan(fe, len(prob.moves), dp, rng, prob.scene.params.tie_tolerance)
