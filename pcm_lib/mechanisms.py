"""Counterfactual probes: does each of the paper's mechanisms decide the subject's moves?

A mechanism is one parameter of a subject's decision that the paper manipulates
(its Tables 3-6): the depth of processing dp, the prediction of the others
(Pred), the weight of another's perspective in the cost (I^m_{s,s,b}), Scb (the
other's field aimed at the subject in imagination), and the world attributed to
another (true or false belief).  To these we add the preferences the subject
has inferred so far (Appendix 'Inverse inference'), whose counterfactual is the
preferences it started with.

The probe re-plans the decision a mind actually faced (its ``PlanningProblem``)
with that one mechanism removed, and asks whether the move the mind made is
still among the best first moves.  Nothing here knows a situation or a
condition: a mechanism is probed wherever the decision uses it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .inference import certainty
from .mind import Mind
from .perspective import view_fields
from .planning import PlanningProblem, plan_fast
from .visibility import visible

MECHANISMS = ("dp_minus_one", "pred_off", "other_perspective_off", "scb_off", "true_belief", "initial_prefs")
DESCRIPTIONS = {
    "dp_minus_one": "dp lowered by one",
    "pred_off": "Pred off (the others not predicted)",
    "other_perspective_off": "the others' perspectives dropped from the cost (I^m_{s,s,b} = 0, b != s)",
    "scb_off": "Scb off (the other's imagined field not aimed at the subject)",
    "true_belief": "the world attributed to each other agent replaced by the subject's own",
    "initial_prefs": "the inferred preferences replaced by the initial ones (no emotion reading)",
}


def counterfactuals(prob: PlanningProblem, initial_prefs: np.ndarray | None = None,
                    tol: float = 1e-12) -> dict[str, PlanningProblem]:
    """Each mechanism the decision uses, removed alone: name -> the changed problem.

    A mechanism is absent (no entry) when removing it would not change the
    problem: dp = 1, Pred or Scb off already, no weight on another's
    perspective, attributed worlds equal to the subject's own, preferences as
    they started (or ``initial_prefs`` not given).
    """
    out: dict[str, PlanningProblem] = {}
    s, a = prob.subject, prob.scene.n_agents
    others = prob.others
    if prob.dp > 1:
        out["dp_minus_one"] = replace(prob, dp=prob.dp - 1)
    if prob.pred and others:
        out["pred_off"] = replace(prob, pred=False)
    if others and prob.im[s, others].sum() > 0 and prob.im[s, s] > 0:
        im = prob.im.copy()
        im[s, others] = 0.0
        im[s] /= im[s].sum()
        out["other_perspective_off"] = replace(prob, im=im)
    if prob.scb and others and prob.im[s, others].sum() > 0:
        out["scb_off"] = replace(prob, scb=False)
    objects = prob.poses[a:]
    differs = [b for b in others if np.abs(prob.attributed[b, a:] - objects).max(initial=0.0) > tol]
    if differs:
        att = prob.attributed.copy()
        att[differs, a:] = objects
        out["true_belief"] = replace(prob, attributed=att)
    if initial_prefs is not None and np.abs(np.asarray(initial_prefs) - prob.prefs).max() > tol:
        out["initial_prefs"] = replace(prob, prefs=np.array(initial_prefs, dtype=float))
    return out


def best_first_moves(prob: PlanningProblem) -> np.ndarray:
    """(M,) bool: the first moves of the best paths (argmin* before its random draw)."""
    plan = plan_fast(prob, np.random.default_rng(0))
    per_first = plan.first_move_fe
    return per_first <= per_first.min() + prob.scene.params.tie_tolerance


def first_move_changes(prob: PlanningProblem, move: int, initial_prefs: np.ndarray | None = None) -> dict[str, bool]:
    """For each mechanism the decision uses: would the move made no longer be a best first move without it?"""
    return {name: not bool(best_first_moves(cf)[move]) for name, cf in counterfactuals(prob, initial_prefs).items()}


def attributed_certainty(mind: Mind, other: int) -> np.ndarray:
    """(E,) c_{s,a,e} = (1 - sigma_{s,a})(1 - sigma_{a,e}) as the mind's inference uses it; c_{s,a,a} = 0."""
    sc, s = mind.scene, mind.subject
    own = mind.beliefs.own.poses
    world = mind.beliefs.attributed_poses()[other]
    mine = view_fields(sc, np.array([s]), own[None, s], own[None])
    theirs = view_fields(sc, np.array([other]), world[None, other], world[None])
    c = certainty(mine.sigma[0, other], theirs.sigma[0])
    c[other] = 0.0
    return c


def mutual_sight(scene, poses: np.ndarray, a: int, b: int) -> bool:
    """Whether agents a and b see each other now (perception's visibility rule)."""
    return bool(visible(scene, poses, a)[b] and visible(scene, poses, b)[a])


@dataclass(frozen=True)
class Probe:
    """What the probe records of one tick of the subject (diagnostics, not behaviour)."""

    tick: int
    held: bool
    move: int
    changes: dict[str, bool]  # mechanism -> first move changed (only the mechanisms the decision uses)
    valences: np.ndarray  # (A,) valence each agent expressed this tick
    mutual: bool  # subject and the other see each other
    certainty: np.ndarray  # (E,) c_{s,o,e} of the subject about the other o
    own_prefs: np.ndarray  # (E,) p_{s,s,.} after this tick's inference
    other_prefs: np.ndarray  # (E,) p_{s,o,.} after this tick's inference
    fe_other: float  # the other's own C_o of this tick
    blocked: bool = False  # the subject's move was blocked in the world


def probe_tick(minds: list[Mind], poses: np.ndarray, decisions, held: set[int], subject: int = 0,
               other: int = 1, counterfactual: bool = True) -> Probe:
    """Probe the subject's decision of this tick (call after every mind has stepped, before the moves)."""
    mind = minds[subject]
    d = decisions[subject]
    is_held = subject in held
    changes = {}
    if counterfactual and not is_held:
        changes = first_move_changes(mind.problem(), d.move, mind.spec.prefs)
    return Probe(
        tick=int(d.tick), held=is_held, move=int(d.move), changes=changes,
        valences=np.array([x.valence for x in decisions]),
        mutual=mutual_sight(mind.scene, poses, subject, other),
        certainty=attributed_certainty(mind, other), own_prefs=mind.prefs[subject].copy(),
        other_prefs=mind.prefs[other].copy(), fe_other=float(decisions[other].fe),
    )


def probe_run(setup, initial: np.ndarray, seed: int, subject: int = 0, other: int = 1,
              counterfactual_ticks: tuple[int, int] = (3, 69)) -> tuple[list, list[Probe]]:
    """One run of the pure loop (``simulation.run``) with the subject probed at every tick.

    Counterfactual re-planning is done on the ticks in ``counterfactual_ticks``
    (0-based, inclusive; iterations 4-70 by default); the other records at every
    tick.  Returns the run's tick records and the probes.
    """
    from .simulation import make_minds, run
    from .world import World

    minds = make_minds(setup, initial, seed)
    events = World(setup.scene, initial, setup.events)
    probes: list[Probe] = []

    def on_tick(rec) -> None:
        lo, hi = counterfactual_ticks
        p = probe_tick(minds, rec.poses, rec.decisions, events.held(rec.tick), subject, other, lo <= rec.tick <= hi)
        probes.append(replace(p, blocked=bool(rec.blocked[subject])))

    records = run(setup, initial, seed, on_tick=on_tick, minds=minds)
    return records, probes
