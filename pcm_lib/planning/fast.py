"""The fast planner: every node of a tree level evaluated in one batch.

Same semantics as ``reference.plan_reference`` (Algorithm 6 with Algorithm 5's
prediction at every imagined step).  A level of N nodes becomes one batch of
fields: the costs of its N * M children and the candidate moves of every other
agent from each child (the prediction the next level needs) go through a
single clipping pass, so depth dp costs dp + 1 batched evaluations instead of
M^dp Python-level node visits.
"""

from __future__ import annotations

import numpy as np

from .problem import (
    Plan, PlanningProblem, candidate_poses, evaluate, first_min, make_plan, other_request, subject_request, world_of,
)


def _expand(agents: np.ndarray, mover: int, cand: np.ndarray) -> np.ndarray:
    """States (N, A, 3) x mover's candidates (N, M, 3) -> children (N * M, A, 3)."""
    n, m = cand.shape[:2]
    children = np.repeat(agents[:, None], m, axis=1)
    children[:, :, mover] = cand
    return children.reshape(n * m, *agents.shape[1:])


def _prediction_requests(prob: PlanningProblem, agents: np.ndarray):
    """Each other agent's candidate poses (N, M, 3) and the requests for their costs."""
    out = []
    for a in prob.others:
        cand = candidate_poses(prob, a, world_of(prob, a, agents))
        out.append((a, cand, other_request(prob, a, _expand(agents, a, cand))))
    return out


def _apply_predictions(prob: PlanningProblem, agents: np.ndarray, preds, costs) -> np.ndarray:
    """Every other agent moved by its predicted argmin (Algorithm 5), (N, A, 3)."""
    out = agents.copy()
    n = agents.shape[0]
    for (a, cand, _), cost in zip(preds, costs):
        pick = first_min(cost.reshape(n, -1), prob.scene.params.tie_tolerance)
        out[:, a] = cand[np.arange(n), pick]
    return out


def predict_others(prob: PlanningProblem, agents: np.ndarray) -> np.ndarray:
    """Every other agent's predicted next pose in each state, (N, A, 3)."""
    preds = _prediction_requests(prob, agents)
    return _apply_predictions(prob, agents, preds, evaluate(prob, [r for _, _, r in preds]))


def plan_fast(prob: PlanningProblem, rng: np.random.Generator) -> Plan:
    """FE(path) = sum_k (1/dp) C_s(m^k, X^k) for every path, level by level."""
    s, dp = prob.subject, prob.dp
    agents = prob.poses[None, : prob.scene.n_agents].copy()
    if prob.pred:
        agents = predict_others(prob, agents)
    fe = np.zeros(1)
    for level in range(dp):
        cand = candidate_poses(prob, s, world_of(prob, s, agents))
        m = cand.shape[1]
        children = _expand(agents, s, cand)
        preds = _prediction_requests(prob, children) if prob.pred and level < dp - 1 else []
        costs = evaluate(prob, [subject_request(prob, children)] + [r for _, _, r in preds])
        fe = np.repeat(fe, m) + costs[0] / dp
        agents = _apply_predictions(prob, children, preds, costs[1:]) if preds else children
    return make_plan(fe, len(prob.moves), dp, rng, prob.scene.params.tie_tolerance)
