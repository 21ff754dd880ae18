"""One agent's mind: observation -> beliefs -> inference -> plan -> move + valence.

The inner loop of Algorithms 2-5 for one agent, with nothing but what the
agent itself observes: its own pose, the entities it sees, and the valence the
other agents express.  Everything else it knows is its own belief.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .beliefs import Beliefs, Sighting
from .emotion import emotions
from .inference import update_attributed_row, update_own
from .influence import normalise_rows
from .moves import MoveSet
from .perspective import (PLACEMENT_MEMO_SIZE, FieldMemo, FieldView, Scene, field_free_energy_floats, field_values,
                          values_free_energy_floats)
from .planning import Plan, PlanningProblem, cost_terms, plan_fast, plan_reference
from .planning.problem import aim_at, tree_path


@dataclass(frozen=True)
class AgentSpec:
    """The parameters the paper names for one agent (Tables 3-6)."""

    name: str
    prefs: np.ndarray  # (A, E) p_{s,a,e}
    ip: np.ndarray  # (A, A) I^p_{s,a,b}, rows up to a factor
    im: np.ndarray  # (A, A) I^m_{s,a,b}, rows up to a factor
    dp: int = 1
    pred: bool = False
    scb: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "prefs", np.array(self.prefs, dtype=float))
        object.__setattr__(self, "ip", normalise_rows(self.ip))
        object.__setattr__(self, "im", normalise_rows(self.im))
        if ((self.prefs < 0) | (self.prefs > 1)).any():
            raise ValueError(f"{self.name}: preferences must lie in [0, 1]")
        if self.dp < 1:
            raise ValueError(f"{self.name}: dp must be >= 1")


@dataclass(frozen=True)
class Decision:
    """What a mind does in one tick, and the internal state behind it (diagnostics)."""

    tick: int
    move: int
    move_name: str
    valence: float
    e_pos: float
    e_neg: float
    fe: float  # C_s of the current state
    plan_fe: float  # FE of the chosen path
    mu: np.ndarray  # (E,) own perceived values (own entry = q_n)
    sigma: np.ndarray  # (E,)
    prefs: np.ndarray  # (A, E) after this tick's inference



class _Appraisal(NamedTuple):
    """The last ``Mind._appraise``: what it keyed on, the fields it used and what it gave."""

    where: bytes  # the own pose and the objects of the perspectives C_s weighs
    key: bytes  # ``where`` and the preferences of those perspectives and the subject's own
    view: FieldView  # the subject's own field
    batch: FieldView  # C_s's fields, one row per perspective weighed
    out: tuple  # (fe, view, mu, e+, e-)
    mine: bytes  # q_s
    terms: tuple | None  # (each perspective's preferences as bytes, its term of C_s), when C_s weighs others

class Mind:
    """A PCM agent.  Pure: the caller feeds observations and carries out moves."""

    def __init__(self, scene: Scene, subject: int, spec: AgentSpec, initial_poses: np.ndarray,
                 kinds: tuple[str | None, ...] | None = None, seed: int = 0, planner: str = "fast",
                 placements: dict[bytes, list] | None = None):
        """``placements``: a store of field placements shared with the other minds of the scene
        (``FieldMemo``'s ``store``; None: the mind's own).  Sharing changes no bit of any decision."""
        a, e = scene.n_agents, scene.n_entities
        if spec.prefs.shape != (a, e) or spec.ip.shape != (a, a) or spec.im.shape != (a, a):
            raise ValueError(f"{spec.name}: prefs must be ({a}, {e}), I^p and I^m ({a}, {a})")
        self.scene = scene
        self.subject = subject
        self.spec = spec
        self.moves = MoveSet.from_params(scene.params)
        self.prefs = spec.prefs.copy()
        self.beliefs = Beliefs.initial(subject, a, kinds or (None,) * e, initial_poses)
        self.rng = np.random.default_rng(seed)
        self._plan = {"fast": plan_fast, "reference": plan_reference}[planner]
        self._fields = (FieldMemo(scene) if placements is None  # the fields of the last ticks, by their exact inputs
                        else FieldMemo(scene, placements=PLACEMENT_MEMO_SIZE * scene.n_agents, store=placements))
        self._last_plan: tuple[bytes, Plan, np.ndarray | None] | None = None  # problem, plan, its tied first moves
        self._last_appraisal: _Appraisal | None = None
        self._last_inference: tuple | None = None  # the last ``infer`` that heard someone: inputs, prefs, certainties
        self._last_sigma: tuple | None = None  # its sigmas (lists) by the poses they read
        self._problem: tuple[bytes, PlanningProblem] | None = None  # the last ``problem``, by its inputs
        self.tick = -1
        self.plan: Plan | None = None  # the last step's plan, with its tree (None when held in place)
        self.imagined_terms: tuple | None = None  # (tree, leaves, terms) of the last ``imagination``
        self.certainty = np.zeros((a, e))  # c_{s,a,e} of the last update of each row a
        self.certainty_tick = np.full(a, -1)  # the tick of that update (-1: never)

    # --- inference (Appendix 'Inverse inference on preferences') -----------------
    def infer(self, valences: dict[int, float]) -> None:
        """Update p_{s,a,.} from each other agent's expressed valence, then q_s by I^p.

        The certainty c_{s,a,e} reads only sigma of the subject's own field and
        of the field it attributes to a: one batch of sigmas, no volumes.
        """
        s, sc = self.subject, self.scene
        own = self.beliefs.own.poses
        heard = [(a, v) for a, v in valences.items() if a != s]
        if not heard:
            self.prefs[s] = update_own(self.prefs, self.spec.ip[s], s)
            return
        # the update is a pure function of p^t, the valences and the poses sigma reads: equal ones repeat it
        attributed = self.beliefs.attributed
        where = (tuple(a for a, _ in heard), b"|".join([own.tobytes()] + [attributed[a].poses.tobytes() for a, _ in heard]))
        key = (self.prefs.tobytes(), where, tuple(heard))  # valences equal as floats: -0.0 and 0.0 give g the same f
        last = self._last_inference
        if last is not None and last[0] == key:
            self.prefs[...] = last[1]
            for a, _ in heard:
                self.certainty[a], self.certainty_tick[a] = last[2][a], self.tick
            return
        before = self.prefs.copy()  # the own update reads p^t, not this tick's inferences
        if self._last_sigma is not None and self._last_sigma[0] == where:  # the poses as they were: their sigmas
            sigma = self._last_sigma[1]
        else:
            viewers, worlds = np.empty((1 + len(heard), 3)), np.empty((1 + len(heard),) + own.shape)
            viewers[0], worlds[0] = own[s], own
            for row, (a, _) in enumerate(heard, start=1):  # the world s attributes to a (``attributed_poses``)
                worlds[row] = attributed[a].poses
                viewers[row] = worlds[row, a]
            sigma = self._fields.sigma(viewers, worlds).tolist()
            self._last_sigma = (where, sigma)
        p = sc.params
        for row, (a, v) in enumerate(heard, start=1):  # certainty and update_attributed, in floats
            self.prefs[a], self.certainty[a] = update_attributed_row(
                self.prefs[a].tolist(), float(v), sigma[0][a], sigma[row], a, p.q_n, p.gain_alpha, p.gain_lambda,
                p.gain_power)
            self.certainty_tick[a] = self.tick
        self.prefs[s] = update_own(before, self.spec.ip[s], s)
        self._last_inference = (key, self.prefs.copy(), {a: self.certainty[a].copy() for a, _ in heard})

    def _present_fields(self, prob: PlanningProblem, own: np.ndarray, used: list[int]) -> tuple[FieldView, FieldView]:
        """The subject's own field and C_s's fields of the current state, one row per perspective C_s weighs.

        C_s's batch holds the rows ``subject_request`` gives ``evaluate_with_fields``
        for the one state ``own`` (b's pose, aimed at the subject under Scb, over
        b's world); when C_s weighs only the subject's own perspective that batch
        is the own field itself, computed once.  Otherwise the own field is its
        own batch, as ``view_fields`` alone gives it (a batch's volumes can
        differ from a lone field's in the last bits).
        """
        s, sc = self.subject, self.scene
        a = sc.n_agents
        poses, worlds = np.empty((len(used), 3)), np.empty((len(used),) + own.shape)
        worlds[:, :a] = own[:a]
        for i, b in enumerate(used):  # as world_of and aim_at, for one state
            worlds[i, a:] = prob.objects[b]
            poses[i] = aim_at(own[None, b], own[None, s])[0] if b != s and prob.scb else own[b]
        batch = self._fields(sc, np.array(used), poses, worlds)
        return (batch if used == [s] else self._fields(sc, np.array([s]), own[None, s], own[None])), batch

    def _appraise(self, prob: PlanningProblem, own: np.ndarray) -> tuple[float, FieldView, np.ndarray, float, float]:
        """C_s of the current state (``subject_cost``), the own field (``_present_fields``), its mu, and E+ and E-.

        The fields are a pure function of the subject's own poses and of the
        objects of the perspectives C_s weighs; C_s, mu and the emotions add
        the preferences of those perspectives and the subject's own.  C_s is
        ``field_free_energy`` of its fields (its float path, the same bits), row by
        row, weighted as ``evaluate_with_fields`` weighs them.  Poses equal bit for bit to the
        last tick's reuse its fields, where a perspective whose preferences are
        unchanged keeps its term; with q_s equal too mu and the emotions, and
        all preferences equal reuse everything (shared: read it, do not write it).
        """
        s, sc = self.subject, self.scene
        weights = prob.im[s]
        used = [b for b in range(sc.n_agents) if weights[b] != 0.0]
        where = b"|".join([own.tobytes()] + [prob.objects[b].tobytes() for b in used if b != s])
        mine = prob.prefs[s].tobytes()
        rows = [prob.prefs[b].tobytes() for b in used]
        key = b"|".join([where, mine] + rows)
        last = self._last_appraisal
        if last is not None and last.key == key:
            return last.out
        if last is not None and last.where != where:
            last = None  # new fields: nothing of the last appraisal holds
        view, batch = (last.view, last.batch) if last is not None else self._present_fields(prob, own, used)
        mu = emotion = terms = None
        if used == [s]:  # C_s's batch is the own field: its mu serves both
            values = field_values(sc, view, prob.prefs[s])
            fe_b, mu = values_free_energy_floats(sc, batch, values), values[0]
        else:
            # each row of C_s's batch is one perspective's term: those with their preferences unchanged stay
            kept = last.terms if last is not None else None
            fe_b = kept[1].copy() if kept is not None else np.empty(len(used))
            again = [i for i, r in enumerate(rows) if kept is None or r != kept[0][i]]
            if len(again) == len(used):  # every row: the batch as it is
                fe_b[:] = field_free_energy_floats(sc, batch, prob.prefs[used])
            elif again:
                fe_b[again] = field_free_energy_floats(sc, FieldView(*(x[again] for x in (
                    batch.viewers, batch.v_p, batch.gamma, batch.sigma))), prob.prefs[[used[i] for i in again]])
            terms = (rows, fe_b)
            if last is not None and last.mine == mine:  # the own field and q_s as they were: mu and the emotions
                mu, emotion = last.out[2], last.out[3:]
        fe = float((weights[used] @ fe_b.reshape(len(used), 1))[0])
        if mu is None:
            mu = field_values(sc, view, prob.prefs[s])[0]
        if emotion is None:  # as floats: the step's valence e+ - e- is then one float subtraction
            emotion = tuple(map(float, emotions(mu[np.arange(sc.n_entities) != s], sc.params.q_n,
                                                sc.params.emotion_exponent)))
        out = (fe, view, mu) + tuple(emotion)
        self._last_appraisal = _Appraisal(where, key, view, batch, out, mine, terms)
        return out

    def _decide(self, prob: PlanningProblem) -> Plan:
        """The planner's decision; a problem equal bit for bit to the last one reuses its path FEs.

        A planner is a pure function of the problem up to ``make_plan``, which
        alone draws from the generator (ties), so the reuse draws as it would:
        among the same tied first moves (kept with the plan), by the draw its
        ``rng.choice`` makes (tests/test_planning.py holds the two to the same bits);
        a plan whose first move has no tie is given again as it is.
        """
        if self._problem is not None and self._problem[1] is prob:
            key = self._problem[0]  # the same bytes: own poses, the attributed worlds with it, prefs
        else:
            key = b"|".join(np.ascontiguousarray(x).tobytes() for x in (prob.poses, prob.attributed, prob.prefs))
        last = self._last_plan
        if last is not None and last[0] == key:
            plan, firsts = last[1], last[2]
            if firsts is None:  # as choose_first_move: the distinct first moves of the paths within tol of the best
                best = plan.path_fe <= plan.path_fe.min() + self.scene.params.tie_tolerance
                firsts = np.logical_or.reduce(best.reshape(len(self.moves), -1), axis=1).nonzero()[0]
                self._last_plan = (key, plan, firsts)
            if len(firsts) == 1:  # make_plan draws nothing and gives this plan again
                return plan
            # choose_first_move's rng.choice(firsts): Generator.choice of an array of n draws integers(0, n)
            move = int(firsts[self.rng.integers(0, len(firsts))])
            return Plan(move, float(plan.first_move_fe[move]), plan.first_move_fe, plan.path_fe, plan.tree)
        plan = self._plan(prob, self.rng)
        self._last_plan = (key, plan, None)
        return plan

    # --- one tick -------------------------------------------------------------------
    def problem(self) -> PlanningProblem:
        """The decision the mind faces now; beliefs and preferences equal bit for bit to the last one's give it again.

        Shared when given again: read it, do not write it.
        """
        b = self.beliefs
        own = b.own.poses.tobytes()  # the bytes of (own, attributed_poses(), prefs), the worlds row by row
        worlds = b"".join(own if a == self.subject else w.poses.tobytes() for a, w in enumerate(b.attributed))
        key = b"|".join((own, worlds, self.prefs.tobytes()))
        if self._problem is not None and self._problem[0] == key:
            return self._problem[1]
        attributed = b.attributed_poses()  # a new array, row s the own model
        if self._problem is None:
            prob = PlanningProblem(
                self.scene, self.subject, b.own.poses.copy(), attributed,
                self.prefs.copy(), self.spec.im, self.spec.dp, self.spec.pred, self.spec.scb, self.moves,
            )
        else:  # the same parameters: the constructor's work on them stays as it was
            prob = PlanningProblem.after(self._problem[1], b.own.poses.copy(), attributed, self.prefs.copy())
        self._problem = (key, prob)
        return prob

    def step(self, tick: int, own_pose: np.ndarray, sightings: list[Sighting], valences: dict[int, float],
             hold: bool = False) -> Decision:
        """Observe, infer, express, plan.  ``hold``: the scene keeps the agent in place."""
        self.tick = tick
        sc, s = self.scene, self.subject
        self.beliefs.update(np.asarray(own_pose, dtype=float), sightings, tick, sc.params)
        self.infer(valences)
        own = self.beliefs.own.poses
        prob = self.problem()
        fe, view, mu, e_pos, e_neg = self._appraise(prob, own)
        self.plan = None
        if hold:
            move, plan_fe = self.moves.index("stay"), fe
        else:
            self.plan = self._decide(prob)
            move, plan_fe = self.plan.move, self.plan.fe
        mu = mu.copy()
        mu[s] = sc.params.q_n
        return Decision(tick, move, self.moves.names[move], float(e_pos - e_neg), float(e_pos), float(e_neg),
                        fe, plan_fe, mu, view.sigma[0].copy(), self.prefs.copy())


def imagination(mind: Mind, decision: Decision) -> dict:
    """What ``mind`` imagined and attributes behind ``decision``, its last step, as JSON-ready data.

    The fields of ``messages.MindMsg`` after the common ones: the best path
    under the chosen first move, each of its steps with the others' predicted
    moves, every agent's imagined pose, C_s and its summands (``cost_terms``,
    times a_k = 1/dp); the FE of each first move and the margin of the choice,
    and the best path under the next best first move with its summands (rival);
    the subject's own world, the objects of the world it attributes to each
    other agent, p_{s,a,e} and the certainties of the last updates.
    """
    if decision.tick != mind.tick:
        raise ValueError(f"decision of tick {decision.tick}, but the mind's last step was tick {mind.tick}")
    sc = mind.scene
    a, names = sc.n_agents, list(sc.names)
    prob = mind.problem()
    plan = mind.plan
    out = {
        "entities": names, "planned": plan is not None, "dp": prob.dp, "moves": list(mind.moves.names),
        "first_move_fe": [], "chosen": decision.move_name, "fe": float(decision.plan_fe), "margin": None,
        "own": {n: tuple(map(float, p)) for n, p in zip(names, prob.poses)}, "path": [],
        "attributed": {names[b]: {n: tuple(map(float, p)) for n, p in zip(names[a:], prob.objects[b])}
                       for b in prob.others},
        "prefs": prob.prefs.tolist(), "certainty": mind.certainty.tolist(),
        "certainty_tick": mind.certainty_tick.tolist(),
    }
    if plan is None:
        return out
    path = plan.best_path()
    moves, m = mind.moves.names, len(mind.moves)
    others = np.where(np.arange(m) == plan.move, np.inf, plan.first_move_fe)
    rival = None
    if m > 1:  # the best path under the next best first move (the first such move at a tie)
        per = plan.path_fe.reshape(m, -1)
        second = int(others.argmin())
        rival = tree_path(plan.tree, m, second * per.shape[1] + int(per[second].argmin()))
    leaves = (path.leaf, -1 if rival is None else rival.leaf)
    memo = mind.imagined_terms  # a plan reused from the last tick (the same tree) has the same terms
    if memo is not None and memo[0] is plan.tree and memo[1] == leaves:
        terms = memo[2]
    else:
        states = path.agents if rival is None else np.concatenate([path.agents, rival.agents])
        terms = cost_terms(prob, states) / prob.dp
        mind.imagined_terms = (plan.tree, leaves, terms)
    out.update(first_move_fe=plan.first_move_fe.tolist(), fe=float(plan.fe),
               margin=float(others.min() - plan.fe) if rival is not None else None)
    if rival is not None:
        out["rival"] = {"moves": [moves[j] for j in rival.moves], "fe": float(rival.fe),
                        "terms": terms[prob.dp:].sum(axis=0).tolist(),
                        "blocked": blocked_in_imagination(prob, rival, mind.moves.index("stay"))}
    out["path"] = [{
        "move": moves[path.moves[k]],
        "predicted": {names[o]: moves[path.predicted[k, o]] for o in prob.others if path.predicted[k, o] >= 0},
        "poses": {names[b]: tuple(map(float, path.agents[k, b])) for b in range(a)},
        "cost": float(path.costs[k]), "fe": float(path.costs[k] / prob.dp), "terms": terms[k].tolist(),
    } for k in range(prob.dp)]
    return out


def blocked_in_imagination(prob: PlanningProblem, path, stay: int) -> list[bool]:
    """Per imagined step of ``path``: the subject moved (not ``stay``) and its pose stayed as it was."""
    s = prob.subject
    before = np.concatenate([prob.poses[None, s], path.agents[:-1, s]])
    return [bool(path.moves[k] != stay and (path.agents[k, s] == before[k]).all()) for k in range(len(path.moves))]


def mind_state(mind: Mind) -> dict:
    """Everything a mind has learnt, as JSON-ready data (for checkpoints)."""
    b = mind.beliefs
    return {
        "tick": mind.tick,
        "prefs": mind.prefs.tolist(),
        "own": {"poses": b.own.poses.tolist(), "last_seen": b.own.last_seen.tolist()},
        "attributed": [{"poses": w.poses.tolist(), "last_seen": w.last_seen.tolist()} for w in b.attributed],
        "witnessing": b.witnessing.tolist(),
        "labels": b.labels.tolist(),
        "tracks": {str(k): v for k, v in b.tracks.items()},
        "rng": mind.rng.bit_generator.state,
        "certainty": mind.certainty.tolist(),
        "certainty_tick": mind.certainty_tick.tolist(),
    }


def restore_mind(mind: Mind, state: dict) -> None:
    """Put a mind back where ``mind_state`` found it."""
    from .beliefs import WorldModel

    b = mind.beliefs
    prefs = np.array(state["prefs"], dtype=float)
    if prefs.shape != mind.prefs.shape:
        raise ValueError("checkpoint does not match this scene")
    mind.tick = int(state["tick"])
    mind.prefs = prefs
    b.own = WorldModel(np.array(state["own"]["poses"], dtype=float), np.array(state["own"]["last_seen"], dtype=int))
    b.attributed = [WorldModel(np.array(w["poses"], dtype=float), np.array(w["last_seen"], dtype=int))
                    for w in state["attributed"]]
    b.witnessing = np.array(state["witnessing"], dtype=bool)
    b.labels = np.array(state["labels"], dtype=int)
    b.tracks = {int(k): int(v) for k, v in state["tracks"].items()}
    mind.rng.bit_generator.state = state["rng"]
    if "certainty" in state:
        mind.certainty = np.array(state["certainty"], dtype=float)
        mind.certainty_tick = np.array(state["certainty_tick"], dtype=int)
