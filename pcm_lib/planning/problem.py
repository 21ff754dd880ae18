"""What a subject plans with, and the costs both planners evaluate.

Sections: Model > 'Action selection steps' (the cost C_s of a move),
Appendix 'Intermediary case' (omega_{s,a,e} = I^m_{s,s,a} / (|E| - 1)),
Appendix 'More sophisticated case' (others predicted as first-order agents with
the subject's beliefs: p~_a = p_s, I~^m_{a,a,.} = I^m_{s,a,.}), and Situation 3
(Scb: in imagination, the other's field is always aimed at the subject).

All functions take a batch of imagined states, ``agents`` (N, A, 3): the poses
of every agent in each state.  Objects do not move (Appendix 'Remark on update
rules'); where they are depends on whose world model is used: the subject's
own, or the one it attributes to another agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..appraisal import perceived_value, view_kl
from ..moves import MoveSet, resolve_moves
from ..params import ModelParams
from ..perspective import FieldView, Scene, _pose_geometry, field_free_energy, pose_table, view_fields


def imagined_step_lengths(forward_m: np.ndarray, dp: int, params: ModelParams) -> np.ndarray:
    """The forward distance of each move at each imagined depth, (dp, M).

    Parameters
    ----------
    forward_m : ndarray, shape (M,)
        Each move's forward distance in the world, in metres.
    dp : int
        The depth of the tree.
    params : ModelParams
        Gives ``imagined_step_scale`` (s) and ``imagined_step_growth`` (g).

    Returns
    -------
    ndarray, shape (dp, M)
        Row k - 1: forward_m * (s + g (k - 1)), the moves imagined at depth k.

    Notes
    -----
    Appendix, 'Note on performance' (b): '"Blurring" while planning ... movement
    actions could be faster while predicting (speed(agent) < speed_pred(agent))
    and accelerate with tree depth.'  The speed grows linearly with depth, the
    simplest form of 'accelerate' (the paper gives no law and no figure).  Turns
    are not scaled: the paper's repertoire sets 'moving in a given direction'
    apart from 'orienting in a given direction', and its 'speed' is a speed of
    movement.  With g = 0 every depth moves at s times the world's step
    (docs/model.md, rows 'speed in imagination' and 'acceleration with depth').
    """
    scale, growth = params.imagined_step_scale, params.imagined_step_growth
    return np.array([scale + growth * k for k in range(dp)])[:, None] * np.asarray(forward_m, dtype=float)[None]


@dataclass(frozen=True, eq=False)
class PlanningProblem:
    """A subject's decision: its beliefs, parameters and the move set."""

    scene: Scene
    subject: int
    poses: np.ndarray  # (E, 3) the subject's world model
    attributed: np.ndarray  # (A, E, 3) world model the subject attributes to each agent
    prefs: np.ndarray  # (A, E) p_{s,a,e}
    im: np.ndarray  # (A, A) normalised I^m_{s,a,b}
    dp: int
    pred: bool
    scb: bool
    moves: MoveSet
    forward_m: np.ndarray = field(init=False)  # (dp, M) imagined step lengths at each depth
    objects: np.ndarray = field(init=False)  # (A, O, 3) objects of each agent's world

    def __post_init__(self) -> None:
        sc = self.scene
        a, e = sc.n_agents, sc.n_entities
        if self.dp < 1:
            raise ValueError("dp must be >= 1")
        if np.shape(self.poses) != (e, 3) or np.shape(self.attributed) != (a, e, 3):
            raise ValueError("poses must be (E, 3) and attributed worlds (A, E, 3)")
        if np.shape(self.prefs) != (a, e) or np.shape(self.im) != (a, a):
            raise ValueError("prefs must be (A, E) and I^m (A, A)")
        attributed = np.array(self.attributed, dtype=float)
        attributed[self.subject] = self.poses
        object.__setattr__(self, "attributed", attributed)
        object.__setattr__(self, "forward_m", imagined_step_lengths(self.moves.forward_m, self.dp, sc.params))
        object.__setattr__(self, "objects", attributed[:, a:])

    @classmethod
    def after(cls, last: "PlanningProblem", poses: np.ndarray, attributed: np.ndarray,
              prefs: np.ndarray) -> "PlanningProblem":
        """``last``'s subject, parameters and moves with new beliefs and preferences, owned by the problem.

        The problem ``PlanningProblem(last.scene, last.subject, poses, attributed,
        prefs, last.im, ...)`` builds, without its second copy of ``attributed``
        (whose row ``last.subject`` must already be ``poses``) and with ``last``'s
        step lengths (a function of the fields kept); shapes are checked as there.
        """
        a, e = last.attributed.shape[:2]
        if poses.shape != (e, 3) or attributed.shape != (a, e, 3) or prefs.shape != (a, e):
            raise ValueError("poses must be (E, 3), attributed worlds (A, E, 3) and prefs (A, E)")
        prob = object.__new__(cls)
        for name, value in (("scene", last.scene), ("subject", last.subject), ("poses", poses),
                            ("attributed", attributed), ("prefs", prefs), ("im", last.im), ("dp", last.dp),
                            ("pred", last.pred), ("scb", last.scb), ("moves", last.moves),
                            ("forward_m", last.forward_m), ("objects", attributed[:, a:])):
            object.__setattr__(prob, name, value)
        return prob

    @property
    def others(self) -> list[int]:
        return [a for a in range(self.scene.n_agents) if a != self.subject]


def world_of(prob: PlanningProblem, agent: int, agents: np.ndarray) -> np.ndarray:
    """Entity poses (N, E, 3) in ``agent``'s world: agents as imagined, its objects."""
    n = agents.shape[0]
    objs = np.broadcast_to(prob.objects[agent], (n,) + prob.objects[agent].shape)
    return np.concatenate([agents, objs], axis=1)


def aim_at(viewer_pose: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """The viewer's pose turned to face the target (Scb, Situation 3)."""
    d = target_xy[..., :2] - viewer_pose[..., :2]
    out = viewer_pose.copy()
    out[..., 2] = np.arctan2(d[..., 1], d[..., 0])
    return out


@dataclass(frozen=True)
class CostRequest:
    """A batch of costs to evaluate: sum_b weights[b] * FE of b's field, per state."""

    weights: np.ndarray  # (A,) action-influence row
    viewer_poses: dict[int, np.ndarray]  # b -> (N, 3)
    worlds: dict[int, np.ndarray]  # b -> (N, E, 3)

    @property
    def used(self) -> list[int]:
        return [b for b in range(len(self.weights)) if self.weights[b] != 0.0]


def evaluate(prob: PlanningProblem, requests: list[CostRequest]) -> list[np.ndarray]:
    """Every request's costs, (N_r,) each, from a single batch of fields."""
    return evaluate_with_fields(prob, requests)[0]


def evaluate_with_fields(prob: PlanningProblem, requests: list[CostRequest], keep: bool = False,
                         fields=view_fields) -> tuple[list[np.ndarray], FieldView | None]:
    """``evaluate``, and (``keep``) the batch of fields it evaluated, one row per (request, used b, state).

    ``fields``: what computes the batch (``view_fields``, or a ``perspective.FieldMemo`` of it).
    """
    viewers, poses, worlds, prefs, sizes = [], [], [], [], []
    for r in requests:
        n = next(iter(r.worlds.values())).shape[0]
        sizes.append(n)
        for b in r.used:
            viewers.append(np.full(n, b))
            poses.append(r.viewer_poses[b])
            worlds.append(r.worlds[b])
            prefs.append(np.broadcast_to(prob.prefs[b], (n, prob.scene.n_entities)))
    view = fields(prob.scene, np.concatenate(viewers), np.concatenate(poses), np.concatenate(worlds))
    fe = field_free_energy(prob.scene, view, np.concatenate(prefs))
    out, at = [], 0
    for r, n in zip(requests, sizes):
        used = r.used
        out.append(r.weights[used] @ fe[at : at + n * len(used)].reshape(len(used), n))
        at += n * len(used)
    return out, (view if keep else None)


def subject_request(prob: PlanningProblem, agents: np.ndarray) -> CostRequest:
    """C_s of each state (N,): the I^m-weighted sum of every perspective's free energy.

    C_s = sum_b sum_{e != b} I^m_{s,s,b} / (|E|-1) D_KL(Q(mu_b(e), sigma_b(e)) || P),
    with b's field at b's imagined pose (aimed at the subject when Scb) over b's
    world, and b's preferences as the subject attributes them (p_{s,b,.}).
    """
    s = prob.subject
    poses, worlds = {}, {}
    for b in range(prob.scene.n_agents):
        viewer = agents[:, b]
        if b != s and prob.scb:
            viewer = aim_at(viewer, agents[:, s])
        poses[b] = viewer
        worlds[b] = world_of(prob, b, agents)
    return CostRequest(prob.im[s], poses, worlds)


def other_request(prob: PlanningProblem, agent: int, agents: np.ndarray) -> CostRequest:
    """The cost the subject predicts ``agent`` minimises, (N,) (first-order ToM).

    The other is given the subject's beliefs: preferences p_{s,.,.}, its action
    row I^m_{s,agent,.}, and the world the subject attributes to it.
    """
    world = world_of(prob, agent, agents)
    a = prob.scene.n_agents
    return CostRequest(prob.im[agent], {b: world[:, b] for b in range(a)}, {b: world for b in range(a)})


def subject_cost(prob: PlanningProblem, agents: np.ndarray) -> np.ndarray:
    """C_s of each state in ``agents`` (N, A, 3)."""
    return evaluate(prob, [subject_request(prob, agents)])[0]


def other_cost(prob: PlanningProblem, agent: int, agents: np.ndarray) -> np.ndarray:
    """The predicted cost of ``agent`` in each state."""
    return evaluate(prob, [other_request(prob, agent, agents)])[0]


def candidate_poses(prob: PlanningProblem, mover: int, world: np.ndarray, depth: int) -> np.ndarray:
    """The mover's pose after each move imagined at ``depth`` (1: the first), (N, M, 3), in the given world (N, E, 3)."""
    sc = prob.scene
    others = [i for i in range(sc.n_entities) if i != mover]
    if sc.params.imagined_collisions:
        obstacles, radii = world[:, others, :2], sc.radii[others]
    else:
        obstacles, radii = world[:, :0, :2], sc.radii[:0]
    return resolve_moves(world[:, mover], prob.forward_m[depth - 1], prob.moves.turn_rad, sc.radii[mover], obstacles,
                         radii)


def first_min(values: np.ndarray, tol: float) -> np.ndarray:
    """Index of the first entry within ``tol`` of the minimum, along the last axis.

    How the subject predicts another's argmin: deterministically, so that a
    prediction never depends on the subject's random state (docs/model.md).
    """
    return (values <= np.minimum.reduce(values, axis=-1, keepdims=True) + tol).argmax(axis=-1)


def choose_first_move(path_fe: np.ndarray, n_moves: int, dp: int, rng: np.random.Generator, tol: float) -> int:
    """argmin* of Algorithm 1: the first move of a best path, ties broken at random.

    ``path_fe`` lists every path in lexicographic order of its moves.  The tie
    is among the distinct first moves of the paths within ``tol`` of the best.
    """
    best = path_fe <= path_fe.min() + tol
    firsts = np.logical_or.reduce(best.reshape(n_moves, -1), axis=1).nonzero()[0]
    return int(firsts[0]) if len(firsts) == 1 else int(rng.choice(firsts))


@dataclass(frozen=True)
class Tree:
    """The imagined tree behind a plan, level by level, nodes in lexicographic order of the subject's moves.

    Level k (0-based) holds the M^(k+1) states after the subject's (k+1)-th
    imagined move: ``ids[k]`` (M^(k+1), A) index each agent's pose in
    ``frame`` (P, 3), ``costs[k]`` (M^(k+1),) is C_s of each state, and
    ``predicted[k]`` (M^k, A) each agent's predicted move from the parent node
    (-1 for the subject, and for everyone without Pred).
    """

    frame: np.ndarray
    ids: list[np.ndarray]
    costs: list[np.ndarray]
    predicted: list[np.ndarray]


@dataclass(frozen=True)
class ImaginedPath:
    """One path of a plan's tree: the subject's moves, every agent's imagined poses, each step's cost."""

    leaf: int  # index of the path in ``Plan.path_fe``
    moves: np.ndarray  # (dp,) the subject's imagined moves
    predicted: np.ndarray  # (dp, A) each agent's predicted move at each step (-1: none)
    agents: np.ndarray  # (dp, A, 3) every agent's pose after each step
    costs: np.ndarray  # (dp,) C_s of each state
    fe: float  # sum_k C_s / dp, accumulated as the planners do: Plan.path_fe[leaf]


@dataclass(frozen=True)
class Plan:
    """A decision: the chosen move and the free energies behind it."""

    move: int
    fe: float  # FE of the chosen move's best path
    first_move_fe: np.ndarray  # (M,) best FE among paths starting with each move
    path_fe: np.ndarray  # (M^dp,) every path, lexicographic
    tree: Tree | None = None  # the imagined states behind path_fe

    def best_path(self) -> ImaginedPath:
        """The best path under the chosen first move (the first such path at an exact tie)."""
        if self.tree is None:
            raise ValueError("this plan keeps no tree")
        m = len(self.first_move_fe)
        per = self.path_fe.reshape(m, -1)
        return tree_path(self.tree, m, self.move * per.shape[1] + int(per[self.move].argmin()))


def tree_path(tree: Tree, n_moves: int, leaf: int) -> ImaginedPath:
    """The path ending at ``leaf`` (its index in lexicographic order) read off the tree."""
    dp = len(tree.ids)
    nodes = [leaf // n_moves ** (dp - 1 - k) for k in range(dp)]
    parents = [0] + nodes[:-1]
    agents = np.stack([tree.frame[tree.ids[k][nodes[k]]] for k in range(dp)])
    costs = np.array([tree.costs[k][nodes[k]] for k in range(dp)])
    fe = 0.0
    for c in costs:
        fe = fe + c / dp
    return ImaginedPath(leaf, np.array([n % n_moves for n in nodes]),
                        np.stack([tree.predicted[k][parents[k]] for k in range(dp)]), agents, costs, float(fe))


def make_plan(path_fe: np.ndarray, n_moves: int, dp: int, rng: np.random.Generator, tol: float,
              tree: Tree | None = None) -> Plan:
    move = choose_first_move(path_fe, n_moves, dp, rng, tol)
    per_first = path_fe.reshape(n_moves, -1).min(axis=1)
    return Plan(move, float(per_first[move]), per_first, path_fe, tree)


def replay_path(prob: PlanningProblem, moves: np.ndarray) -> ImaginedPath:
    """A path of the subject's moves walked through the model one state at a time, as Algorithm 6 does.

    At each step the others' predicted moves (Pred: each other's first argmin
    of its predicted cost, ``other_cost``) come first, then the subject's move
    (``candidate_poses``), then C_s of the state (``subject_cost``).
    """
    s, a, n_moves = prob.subject, prob.scene.n_agents, len(prob.moves)
    tol = prob.scene.params.tie_tolerance
    moves = np.asarray(moves, dtype=int)
    if moves.shape != (prob.dp,) or ((moves < 0) | (moves >= n_moves)).any():
        raise ValueError(f"moves must be {prob.dp} indices into the move set of {n_moves}")
    state = prob.poses[:a].copy()
    predicted = np.full((prob.dp, a), -1)
    agents, costs = [], []
    fe, leaf = 0.0, 0
    for k, move in enumerate(moves.tolist()):
        if prob.pred:
            before = state.copy()
            for o in prob.others:
                cand = candidate_poses(prob, o, world_of(prob, o, before[None]), k + 1)[0]
                trials = np.repeat(before[None], n_moves, axis=0)
                trials[:, o] = cand
                predicted[k, o] = int(first_min(other_cost(prob, o, trials), tol))
                state[o] = cand[predicted[k, o]]
        state[s] = candidate_poses(prob, s, world_of(prob, s, state[None]), k + 1)[0, move]
        agents.append(state.copy())
        costs.append(float(subject_cost(prob, state[None])[0]))
        fe = fe + costs[-1] / prob.dp
        leaf = leaf * n_moves + move
    return ImaginedPath(leaf, moves, predicted, np.stack(agents), np.array(costs), float(fe))


def cost_terms(prob: PlanningProblem, agents: np.ndarray) -> np.ndarray:
    """The summands of C_s in each state, (N, A, E): omega_{s,b,e} D_KL of perspective b on entity e.

    omega_{s,b,e} = I^m_{s,s,b} / (|E| - 1) (Model > 'Action selection steps';
    Appendix 'Intermediary case'); zero for e = b and for the perspectives C_s
    does not weigh.  Each summand is the fast planner's (``perspective.pose_kl``'s
    quantities, without its memo: b's pose in the state, aimed at the subject
    under Scb, e's pose in the state or in b's world, p_{s,b,e}), so their sum
    over (b, e) is ``subject_cost`` of the state.
    """
    sc = prob.scene
    p = sc.params
    agents = np.asarray(agents, dtype=float)
    n, a = agents.shape[:2]
    e, s = sc.n_entities, prob.subject
    o = e - a
    weights = prob.im[s]
    out = np.zeros((n, a, e))
    used = np.flatnonzero(weights != 0.0)
    if used.size == 0 or n == 0:
        return out
    # pose ids: agent i in state k at k * a + i; object j of agent b's world at n * a + b * o + j
    xyz = np.concatenate([agents.reshape(-1, 3), prob.objects.reshape(-1, 3)]).T
    frame = np.concatenate([xyz, np.cos(xyz[2:]), np.sin(xyz[2:])])
    table = pose_table(sc, frame, np.concatenate([np.tile(np.arange(a), n), np.tile(np.arange(a, e), a)]))
    k, b, ent = (g.ravel() for g in np.meshgrid(np.arange(n), used, np.arange(e), indexing="ij"))
    keep = ent != b
    k, b, ent = k[keep], b[keep], ent[keep]
    aim = None
    if prob.scb:
        rows = np.flatnonzero(b != s)
        aim = (rows, k[rows] * a + s)
    gamma, v_p, sigma = _pose_geometry(table, k * a + b, np.where(ent < a, k * a + ent, n * a + b * o + ent - a), aim)
    mu = perceived_value(prob.prefs[b, ent], gamma, v_p, sc.v_tot, p.q_n)
    out[k, b, ent] = weights[b] * view_kl(mu, sigma, p.mu0, p.sigma0, p.variance_floor, table.kl_const) / (e - 1)
    return out
