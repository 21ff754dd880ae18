"""Algorithm 3 in one process: render -> predict -> updateEntitiesPositions -> correct.

The minds only ever receive what an agent would receive over the bus: its own
pose, its sightings, and the valence the others expressed at the previous
tick.  This in-process loop is the oracle the distributed run must match.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .metrics import aa_look, aa_move, mean_joint_attention
from .mind import Decision, Mind
from .scenario import Setup
from .visibility import Tracks, sightings
from .world import World


@dataclass
class TickRecord:
    """One iteration: the state each agent observed, and what it did."""

    tick: int
    poses: np.ndarray  # (E, 3) at the start of the tick, after scripted events
    decisions: list[Decision]
    blocked: list[bool]
    events: list[str] = field(default_factory=list)
    held: frozenset[int] = frozenset()  # the agents the scene kept in place


def agent_seeds(seed: int, n_agents: int) -> list[int]:
    """Independent, reproducible seeds for each agent's tie-breaking."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n_agents)]


def make_minds(setup: Setup, initial: np.ndarray, seed: int, planner: str = "fast") -> list[Mind]:
    """One mind per agent, sharing one store of field placements (``Mind``'s ``placements``)."""
    seeds = agent_seeds(seed, setup.scene.n_agents)
    placements: dict[bytes, list] = {}
    return [
        Mind(setup.scene, i, spec, initial, setup.kinds, seeds[i], planner, placements)
        for i, spec in enumerate(setup.specs)
    ]


def run(setup: Setup, initial: np.ndarray, seed: int, planner: str = "fast", on_tick=None,
        minds: list[Mind] | None = None) -> list[TickRecord]:
    """Run every iteration of one condition from the given initial poses.

    ``minds`` (default: ``make_minds``) lets a caller keep the minds to look
    into their state from ``on_tick``, which is called after every tick (a
    mind's state stays that of its decision until its next step).
    """
    sc = setup.scene
    world = World(sc, initial, setup.events, setup.iterations)
    minds = make_minds(setup, initial, seed, planner) if minds is None else minds
    tracks = [Tracks.new(sc.n_entities) for _ in minds]
    valence = {i: 0.0 for i in range(sc.n_agents)}  # Table 2: v^0 = 0
    records = []
    now = world.reset()
    while not now.over:
        decisions = []
        for i, mind in enumerate(minds):
            sights = sightings(sc, now.poses, i, tracks[i], setup.kinds)
            heard = {j: v for j, v in valence.items() if j != i}
            decisions.append(mind.step(now.tick, now.poses[i], sights, heard, hold=i in now.held))
        step = world.step({a: d.move for a, d in zip(world.agents, decisions)})
        valence = {i: d.valence for i, d in enumerate(decisions)}
        rec = TickRecord(now.tick, now.poses, decisions, [a in step.blocked for a in world.agents], list(now.events),
                         now.held)
        records.append(rec)
        if on_tick is not None:
            on_tick(rec)
        now = step.next
    return records


def behaviour_metrics(poses: np.ndarray, subject: int, others: list[int], targets: dict[str, int]) -> dict:
    """The behavioural metrics of the subject towards each target (Appendix 'Behavioural metrics').

    Parameters
    ----------
    poses : (..., E, 3) array
        Poses of the entities, at one tick or a stack of ticks.
    subject : int
        The subject's index in ``poses``.
    others : list of int
        The other agents' indices: ``ja_*`` is the subject's joint attention with
        them (``metrics.mean_joint_attention``; with one other, the paper's JA);
        no ``ja_*`` without others.
    targets : dict
        Target name -> its index in ``poses``.

    Returns
    -------
    dict
        ``aa_move_<t>``, ``aa_look_<t>`` and ``ja_<t>`` per target, each of shape ``poses.shape[:-2]``.
    """
    poses = np.asarray(poses, dtype=float)
    me = poses[..., subject, :]
    out = {}
    for name, t in targets.items():
        c = poses[..., t, :]
        out[f"aa_move_{name}"] = aa_move(me, c)
        out[f"aa_look_{name}"] = aa_look(me, c)
        if others:
            out[f"ja_{name}"] = mean_joint_attention(me[..., None, :], poses[..., others, :], c[..., None, :])
    return out


def tick_metrics(setup: Setup, rec: TickRecord, subject: int = 0) -> dict[str, float]:
    """FE, valence and the behavioural metrics (``behaviour_metrics``) of the subject at one tick."""
    d = rec.decisions[subject]
    others = [j for j in range(setup.scene.n_agents) if j != subject]
    targets = {setup.scene.names[t]: t for t in setup.targets}
    metrics = behaviour_metrics(rec.poses, subject, others, targets)
    return {"fe": d.fe, "valence": d.valence, **{k: float(v) for k, v in metrics.items()}}
