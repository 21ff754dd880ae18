"""The fast planner: whole tree levels evaluated in a few batches.

Same semantics as ``reference.plan_reference`` (Algorithm 6 with Algorithm 5's
prediction at every imagined step), organised for numpy:

* Poses by id.  Every pose an agent can reach within dp imagined moves is
  computed once (``_Poses``), with the two possible results of each move from
  it (free or blocked); a tree state is then a row of integer ids and a move is
  a lookup plus the collision test against the other agents, and only against
  those whose reachable footprints can meet the mover's (``_near``: a broad
  phase over all pairs at once, then pose against pose for the pairs it keeps).
* Summands by key.  A cost is a weighted sum over perspectives b and entities
  e != b of D_KL terms, and each term depends only on b's pose (aimed at the
  subject under Scb), e's pose or world, and p_{s,b,e}: a few integer ids.  A
  batch evaluates each distinct term once.
* Few batches.  The only sequential dependency is the prediction: level k + 1
  exists once the others' argmin at level k is known.  While the joint outcomes
  of that argmin are few (K = M^(A-1) per node, ``SPECULATION_LIMIT``), a batch
  also carries level k + 1 for every one of them and keeps the actual one
  afterwards, so one batch settles two levels; beyond that (many agents) a
  batch settles one level and only the predicted outcome is ever built.  Subject
  costs never feed back into the tree: they ride along in the next batch.
  With Pred off the whole tree is one batch.
"""

from __future__ import annotations

import numpy as np

from ..moves import blocked
from ..perspective import pose_kl, pose_table
from .problem import Plan, PlanningProblem, Tree, first_min, make_plan

#: Most imagined states a batch takes on speculatively (beyond this, evaluating
#: every outcome costs more than the batch it saves).
SPECULATION_LIMIT = 1500


class _Poses:
    """The poses agents reach in imagination (ids), and each move's free and blocked result.

    ``child[i, m]``: move m from pose i, unobstructed; ``held[i, m]``: the same
    move blocked (position kept, turn done; ``moves.resolve_moves``); ``static[i, m]``:
    m is blocked by an object of the mover's world (agents are tested per state);
    ``next``: each move's result with only the objects in the way; ``near[i]``:
    the agents that can block agent i at all (every other pair's test is skipped).
    A move that leaves a pose unchanged maps to the same id (its subtree is
    shared) while every depth steps alike; when the imagined step grows with
    depth (``problem.imagined_step_lengths``) every move makes a pose of the
    next level, so that a pose's level is the depth it was reached at and the
    move from it is the next depth's.

    Ids: an agent that does not move has one; a mover has a block, its pose at
    the root then level by level the new poses (local index l's children at
    1 + l * n + c, n new poses per parent), so that the tables are arithmetic
    and each level's poses are a few vectorised operations over all movers.
    ``frame`` (5, P): x, y, theta and its cos and sin, computed as ``apply_moves`` does.
    """

    def __init__(self, prob: PlanningProblem, movers: list[int]):
        sc, moves = prob.scene, prob.moves
        a, m, dp = sc.n_agents, len(moves), prob.dp
        fwd, turn = prob.forward_m[0].tolist(), moves.turn_rad.tolist()
        self.prob = prob
        by_depth = bool((prob.forward_m != prob.forward_m[0]).any())
        # each move's free and blocked result as a column of [parent, the parent's new poses]
        moved = [j for j in range(m) if fwd[j] != 0.0 or turn[j] != 0.0 or by_depth]
        free_col = [moved.index(j) + 1 if j in moved else 0 for j in range(m)]
        held_col, extra = [], []
        for j in range(m):
            twin = [i for i in range(m) if fwd[i] == 0.0 and turn[i] == turn[j]]
            if fwd[j] == 0.0 or twin:  # never blocked, or blocked = its pure turn
                held_col.append(free_col[twin[0]] if twin else free_col[j])
            else:
                extra.append(j)
                held_col.append(len(moved) + len(extra))
        n = len(moved) + len(extra)
        # each level's steps; a blocked step keeps x, y (x + 0 cos)
        level_f = np.array([[row[j] for j in moved] + [0.0] * len(extra) for row in prob.forward_m.tolist()])
        step_f = level_f[0]
        step_t = np.array([turn[j] for j in moved + extra])
        still = [i for i in range(a) if i not in movers]
        size = sum(n**k for k in range(dp + 1))  # a mover's block
        expanded = size - n**dp
        start = np.array([len(still) + j * size for j in range(len(movers))])
        self.root = np.empty(a, dtype=np.int64)
        self.root[still] = np.arange(len(still))
        self.root[movers] = start
        total = len(still) + len(movers) * size
        self.owner = np.repeat(still + movers, [1] * len(still) + [size] * len(movers))
        frame = self.frame = np.zeros((5, total))  # zeros: cos and sin below read unset entries too
        frame[:3, : len(still)] = prob.poses[still].T
        block = frame[:, len(still) :].reshape(5, len(movers), size)
        block[:3, :, 0] = prob.poses[movers].T
        np.cos(frame[2], out=frame[3])  # the roots' (the rest is overwritten level by level)
        np.sin(frame[2], out=frame[4])
        lo, width = 0, 1
        for level in range(dp):
            x, y, th = block[0, :, lo : lo + width, None], block[1, :, lo : lo + width, None], block[2, :, lo : lo + width, None]
            new = block[:, :, lo + width : lo + width * (1 + n)].reshape(5, len(movers), width, n)
            np.add(th, step_t, out=new[2])
            np.cos(new[2], out=new[3])
            np.sin(new[2], out=new[4])
            np.add(x, np.multiply(level_f[level], new[3]), out=new[0])
            np.add(y, np.multiply(level_f[level], new[4]), out=new[1])
            lo, width = lo + width, width * n
        local = np.arange(size)[:, None]
        cols = np.array([free_col, held_col])[:, None]  # column c >= 1 of pose l (expanded): its new pose c - 1
        rel = np.where(cols == 0, local, np.where(local < expanded, 1 + local * n, 0) + cols - 1)  # (2, size, M)
        tables = (start[:, None, None] + rel[:, None]).reshape(2, -1, m)
        if still:
            tables = np.concatenate([np.array(still)[None, :, None].repeat(2, axis=0).repeat(m, axis=2), tables], axis=1)
        self.child, self.held = tables
        xy = self.xy = np.ascontiguousarray(frame[:2].T)
        self.collide = sc.params.imagined_collisions
        # a test that cannot succeed is skipped: near[i], the agents whose reachable footprints can meet i's.
        # A mover's positions: its root's and those of the poses a step made (a turn keeps x + 0 cos = x).
        local = np.arange(1, size)
        placed = np.concatenate([[0], local[step_f[(local - 1) % n] != 0.0]])
        mine = [xy[self.root[i] + (placed if i in movers else [0])] for i in range(a)]
        self.near = _near(mine, sc.radii[:a]) if self.collide else [[] for _ in range(a)]
        self.static = None
        if self.collide and prob.objects.shape[1]:
            self.static = self._blocked_by_objects(fwd)
        # each move's result where no other agent is in the way: it depends on the mover's pose only
        self.next = self.child if self.static is None else np.where(self.static, self.held, self.child)

    def _blocked_by_objects(self, fwd: list[float]) -> np.ndarray | None:
        """``static`` as ``moves.blocked`` computes it, coordinates as planes; None if nothing is ever blocked.

        Only moves that step can be blocked (a turn in place never closes in on anything).
        """
        prob, owner = self.prob, self.owner
        radii = prob.scene.radii
        a = prob.scene.n_agents
        steps = [j for j in range(len(fwd)) if fwd[j] != 0.0]
        if not steps:
            return None
        x, y = self.frame[0], self.frame[1]
        ox, oy = prob.objects[owner, :, 0], prob.objects[owner, :, 1]  # (P, O): the objects of the mover's world
        dx, dy = x[:, None] - ox, y[:, None] - oy
        old = (dx**2 + dy**2)[:, None]
        to = self.child[:, steps]
        dx, dy = x[to][..., None] - ox[:, None], y[to][..., None] - oy[:, None]  # (P, S, O)
        new = dx**2 + dy**2
        hit = ((new < np.square(radii[owner][:, None] + radii[a:])[:, None]) & (new < old)).any(axis=2)
        if not hit.any():
            return None
        static = np.zeros(self.child.shape, dtype=bool)
        static[:, steps] = hit
        return static

    def __len__(self) -> int:
        return self.frame.shape[1]

    def moves(self, mover: int, states: np.ndarray) -> np.ndarray:
        """Pose id of ``mover`` after each move from each state (N, A) of ids, (N, M).

        As ``candidate_poses``: the obstacles are the objects of the mover's world
        (tested once per pose) and the other agents where the state has them.
        """
        here = states[:, mover]
        near = self.near[mover]
        if not near:
            return self.next[here]
        sc, xy = self.prob.scene, self.xy
        stop = blocked(xy[here][:, None], xy[self.child[here]], sc.radii[mover], xy[states[:, near]][:, None],
                       sc.radii[near])
        return np.where(stop, self.held[here], self.next[here])


def _near(mine: list[np.ndarray], radii: np.ndarray) -> list[list[int]]:
    """For each agent, the others whose footprints can overlap its own at some of their reachable poses.

    ``mine[i]`` (P_i, 2): every position agent i reaches (its root first).  A
    broad phase over all pairs at once bounds each agent's positions by a disc
    about its root; the pairs whose discs meet are then tested pose against pose,
    as ``moves.blocked`` compares them (squared distances against the squared
    sum of radii), so that a pair left out is one whose test could never succeed.
    """
    a = len(mine)
    size = max(len(p) for p in mine)
    pos = np.stack([np.concatenate([p, np.repeat(p[:1], size - len(p), axis=0)]) for p in mine])  # (A, S, 2)
    spread = np.sqrt(((pos - pos[:, :1]) ** 2).sum(axis=2).max(axis=1))
    gap = np.sqrt(((pos[:, None, 0] - pos[None, :, 0]) ** 2).sum(axis=2))
    maybe = gap <= spread[:, None] + spread[None] + radii[:, None] + radii[None] + 1e-6  # margin for rounding
    first, second = np.triu(maybe, 1).nonzero()
    meet = np.zeros(len(first), dtype=bool)
    chunk = max(1, 2**20 // size**2)
    for lo in range(0, len(first), chunk):
        i, j = first[lo : lo + chunk], second[lo : lo + chunk]
        dx = pos[i, :, None, 0] - pos[j, None, :, 0]
        dy = pos[i, :, None, 1] - pos[j, None, :, 1]
        meet[lo : lo + chunk] = (dx**2 + dy**2 < np.square(radii[i] + radii[j])[:, None, None]).any(axis=(1, 2))
    near: list[list[int]] = [[] for _ in range(a)]
    for i, j in zip(first[meet].tolist(), second[meet].tolist()):
        near[i].append(j)
        near[j].append(i)
    return [sorted(n) for n in near]


def _expand(states: np.ndarray, mover: int, cand: np.ndarray) -> np.ndarray:
    """States (N, A) x mover's candidates (N, M) -> children (N * M, A), lexicographic."""
    n, m = cand.shape
    children = states[:, None].repeat(m, axis=1)
    children[:, :, mover] = cand
    return children.reshape(n * m, states.shape[1])


def _outcomes(states: np.ndarray, cands: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """Every joint move of the others from each state, (N * K, A), the first other slowest."""
    n, m = cands[0][1].shape
    k = m ** len(cands)
    out = states[:, None].repeat(k, axis=1)
    for i, (a, cand) in enumerate(cands):
        out[:, :, a] = cand[:, (np.arange(k) // m ** (len(cands) - 1 - i)) % m]
    return out.reshape(n * k, states.shape[1])


def _picked(prob: PlanningProblem, costs: list[np.ndarray], n: int) -> np.ndarray:
    """Index (N,) of the predicted joint outcome: each other's first argmin (Algorithm 5)."""
    m = len(prob.moves)
    out = np.zeros(n, dtype=np.int64)
    for cost in costs:
        out = out * m + first_min(cost.reshape(n, m), prob.scene.params.tie_tolerance)
    return out


class _Terms:
    """Costs of batches of states as sums of distinct D_KL terms (see the module docstring).

    A request is (who, states): who = -1 for the subject's C_s, else the other
    agent whose predicted cost is wanted (``problem.subject_request`` and
    ``problem.other_request`` say what each sums).  A term's key packs its kind
    (viewer b, entity e, aimed) and the ids of b's pose, of the subject's pose
    if b's field is aimed at it (Scb), and of e's pose; an object's pose in a
    given world gets an id of its own, after the agents' poses.
    """

    def __init__(self, prob: PlanningProblem, poses: _Poses):
        sc = prob.scene
        self.prob = prob
        self.a, self.e = sc.n_agents, sc.n_entities
        self.first_object = len(poses)  # id of object o in world w: first_object + w * n_obj + o
        objects = prob.objects.reshape(-1, 3).T
        frame = np.concatenate([poses.frame, np.concatenate([objects, np.cos(objects[2:]), np.sin(objects[2:])])],
                               axis=1)
        self.table = pose_table(sc, frame, np.concatenate([poses.owner, np.tile(np.arange(self.a, self.e), self.a)]))
        self.bits = max(1, int(frame.shape[1] - 1).bit_length())
        self.key_bits = 3 * self.bits + (2 * self.a * self.e - 1).bit_length()
        if self.key_bits > 62:
            raise ValueError("too many imagined poses for the term keys")
        kinds = np.arange(2 * self.a * self.e)
        self.kind_pref = prob.prefs[(kinds >> 1) // self.e, (kinds >> 1) % self.e]
        self._layout: dict[int, tuple] = {}

    def layout(self, who: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The terms of one state's cost: their keys = ids @ coef + base, and each term's weight."""
        if who not in self._layout:
            prob, a, e, bits = self.prob, self.a, self.e, self.bits
            s = prob.subject
            weights = (prob.im[s] if who < 0 else prob.im[who]).tolist()
            base, coef, w = [], [], []
            for b in range(a):
                if weights[b] == 0.0:
                    continue
                aimed = int(who < 0 and prob.scb and b != s)
                world = b if who < 0 else who
                for ent in range(e):
                    if ent == b:
                        continue
                    col = [0] * a
                    col[b] += 1 << 2 * bits
                    col[s] += aimed << bits
                    if ent < a:
                        col[ent] += 1
                    obj = 0 if ent < a else self.first_object + world * (e - a) + ent - a
                    base.append((((b * e + ent) * 2 + aimed) << 3 * bits) + obj)
                    coef.append(col)
                    w.append(weights[b] / (e - 1))
            self._layout[who] = (np.array(base), np.array(coef, dtype=np.int64).T, np.array(w))
        return self._layout[who]

    def costs(self, requests: list[tuple[int, np.ndarray]]) -> list[np.ndarray]:
        layouts = [self.layout(who) for who, _ in requests]
        keys = [(states @ coef + base).ravel() for (_, states), (base, coef, _) in zip(requests, layouts)]
        uniq, back = _distinct(np.concatenate(keys), self.key_bits)
        values = self.values(uniq)[back]
        out, at = [], 0
        for (_, states), k, (_, _, w) in zip(requests, keys, layouts):
            out.append(values[at : at + k.size].reshape(len(states), len(w)) @ w)
            at += k.size
        return out

    def values(self, keys: np.ndarray) -> np.ndarray:
        """D_KL of each distinct term (the summand of ``field_free_energy``)."""
        bits, mask = self.bits, (1 << self.bits) - 1
        kind = keys >> 3 * bits
        aim = None
        if self.prob.scb:
            aimed = (kind & 1).nonzero()[0]
            aim = (aimed, (keys[aimed] >> bits) & mask)
        return pose_kl(self.table, (keys >> 2 * bits) & mask, keys & mask, self.kind_pref[kind], aim)


def _distinct(keys: np.ndarray, key_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """np.unique(keys, return_inverse=True) for keys in [0, 2**key_bits), without its generality.

    With each key's position packed into its low bits, a sort of values (several
    times faster in numpy than argsort) gives the order too.
    """
    n = len(keys)
    shift = max(1, (n - 1).bit_length())
    if key_bits + shift <= 63:
        packed = np.sort(keys << shift | np.arange(n))
        order, ranked = packed & ((1 << shift) - 1), packed >> shift
    else:
        order = keys.argsort()
        ranked = keys[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(ranked[1:], ranked[:-1], out=new[1:])
    back = np.empty(n, dtype=np.int64)
    back[order] = np.cumsum(new) - 1
    return ranked[new], back


def plan_fast(prob: PlanningProblem, rng: np.random.Generator) -> Plan:
    """FE(path) = sum_k (1/dp) C_s(m^k, X^k) for every path, in about (dp + 1) / 2 batches."""
    s, dp, m, a = prob.subject, prob.dp, len(prob.moves), prob.scene.n_agents
    others = prob.others
    pred = prob.pred and bool(others)
    poses = _Poses(prob, list(range(a)) if pred else [s])
    terms = _Terms(prob, poses)
    x = poses.root[None]  # the root
    costs: list[np.ndarray | None] = [None] * dp
    ids: list[np.ndarray | None] = [None] * dp  # the tree's states, level by level (``Tree``)
    predicted: list[np.ndarray | None] = [None] * dp
    if not pred:
        for k in range(dp):
            x = _expand(x, s, poses.moves(s, x))
            ids[k], predicted[k] = x, np.full((m**k, a), -1)
        return _finish(prob, terms.costs([(-1, lv) for lv in ids]), rng, poses, ids, predicted)
    k_out = m ** len(others)
    pending: list[tuple[int, np.ndarray]] = []  # (level, states) whose C_s is still due
    k = 0  # x: the nodes of level k, before the others' predicted move
    while k < dp:
        n = x.shape[0]
        cands = [(o, poses.moves(o, x)) for o in others]
        reqs = [(-1, st) for _, st in pending] + [(o, _expand(x, o, c)) for o, c in cands]
        last = k + 1 == dp
        spec = n * k_out * m * (1 if last else len(cands) * m) <= SPECULATION_LIMIT
        if spec:
            zs = _outcomes(x, cands)
            zs = _expand(zs, s, poses.moves(s, zs))  # level k + 1 under every outcome
            cands2 = [(o, poses.moves(o, zs)) for o in others] if not last else []
            if last:
                reqs.append((-1, zs))
            reqs += [(o, _expand(zs, o, c)) for o, c in cands2]
        out = terms.costs(reqs)
        for (lv, _), c in zip(pending, out):
            costs[lv] = c
        out = out[len(pending):]
        pending = []
        rows = np.arange(n)
        if not spec:  # the others' predicted moves, then the subject's from there
            y = x.copy()
            predicted[k] = np.full((n, a), -1)
            for (o, cand), cost in zip(cands, out[: len(cands)]):
                predicted[k][:, o] = first_min(cost.reshape(n, m), prob.scene.params.tie_tolerance)
                y[:, o] = cand[rows, predicted[k][:, o]]
            x = _expand(y, s, poses.moves(s, y))
            pending.append((k, x))
            ids[k] = x
            k += 1
            continue
        pick = _picked(prob, out[: len(cands)], n)
        x1 = zs.reshape(n, k_out, m, a)[rows, pick].reshape(n * m, a)
        ids[k], predicted[k] = x1, _joint_moves(pick, others, m, a)
        if last:
            costs[k] = out[-1].reshape(n, k_out, m)[rows, pick].ravel()
            break
        pending.append((k, x1))
        # level k + 1's predictions were evaluated under every outcome: keep the actual one
        sel = [(o, c.reshape(n, k_out, m, m)[rows, pick].reshape(n * m, m)) for o, c in cands2]
        cost2 = [c.reshape(n, k_out, m * m)[rows, pick].ravel() for c in out[len(cands):]]
        pick2 = _picked(prob, cost2, n * m)
        y1 = _outcomes(x1, sel).reshape(n * m, k_out, a)[np.arange(n * m), pick2]
        x = _expand(y1, s, poses.moves(s, y1))
        pending.append((k + 1, x))
        ids[k + 1], predicted[k + 1] = x, _joint_moves(pick2, others, m, a)
        k += 2
    if pending:
        for (lv, _), c in zip(pending, terms.costs([(-1, st) for _, st in pending])):
            costs[lv] = c
    return _finish(prob, costs, rng, poses, ids, predicted)


def _joint_moves(pick: np.ndarray, others: list[int], m: int, a: int) -> np.ndarray:
    """Each agent's move (N, A) in the joint outcomes ``pick`` of ``_outcomes`` (first other slowest); -1 elsewhere."""
    out = np.full((len(pick), a), -1)
    for i, o in enumerate(others):
        out[:, o] = (pick // m ** (len(others) - 1 - i)) % m
    return out


def _finish(prob: PlanningProblem, costs, rng: np.random.Generator, poses: _Poses, ids, predicted) -> Plan:
    m, dp = len(prob.moves), prob.dp
    fe = np.zeros(1)
    for c in costs:
        fe = fe.repeat(m) + c / dp
    tree = Tree(poses.frame[:3].T, ids, list(costs), predicted)
    return make_plan(fe, m, dp, rng, prob.scene.params.tie_tolerance, tree)
