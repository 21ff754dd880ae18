"""Algorithm 3 in one process: render -> predict -> updateEntitiesPositions -> correct.

The minds only ever receive what an agent would receive over the bus: its own
pose, its sightings, and the valence the others expressed at the previous
tick.  This in-process loop is the oracle the distributed run must match.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .metrics import aa_look, aa_move, joint_attention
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


def agent_seeds(seed: int, n_agents: int) -> list[int]:
    """Independent, reproducible seeds for each agent's tie-breaking."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n_agents)]


def make_minds(setup: Setup, initial: np.ndarray, seed: int, planner: str = "fast") -> list[Mind]:
    seeds = agent_seeds(seed, setup.scene.n_agents)
    return [
        Mind(setup.scene, i, spec, initial, setup.kinds, seeds[i], planner) for i, spec in enumerate(setup.specs)
    ]


def run(setup: Setup, initial: np.ndarray, seed: int, planner: str = "fast", on_tick=None,
        minds: list[Mind] | None = None) -> list[TickRecord]:
    """Run every iteration of one condition from the given initial poses.

    ``minds`` (default: ``make_minds``) lets a caller keep the minds to look
    into their state from ``on_tick``, which is called after every tick (a
    mind's state stays that of its decision until its next step).
    """
    sc = setup.scene
    world = World(sc, initial, setup.events)
    minds = make_minds(setup, initial, seed, planner) if minds is None else minds
    tracks = [Tracks.new(sc.n_entities) for _ in minds]
    valence = {i: 0.0 for i in range(sc.n_agents)}  # Table 2: v^0 = 0
    records = []
    for t in range(setup.iterations):
        fired = world.apply_events(t)
        held = world.held(t)
        poses = world.poses.copy()
        decisions = []
        for i, mind in enumerate(minds):
            sights = sightings(sc, poses, i, tracks[i], setup.kinds)
            heard = {j: v for j, v in valence.items() if j != i}
            decisions.append(mind.step(t, poses[i], sights, heard, hold=i in held))
        blocked = [world.apply_move(i, d.move).blocked for i, d in enumerate(decisions)]
        valence = {i: d.valence for i, d in enumerate(decisions)}
        rec = TickRecord(t, poses, decisions, blocked, [ev.action for ev in fired])
        records.append(rec)
        if on_tick is not None:
            on_tick(rec)
    return records


def tick_metrics(setup: Setup, rec: TickRecord, subject: int = 0) -> dict[str, float]:
    """FE, valence and the behavioural metrics of the subject towards each target."""
    d = rec.decisions[subject]
    out = {"fe": d.fe, "valence": d.valence}
    other = 1 - subject if setup.scene.n_agents == 2 else None
    for t in setup.targets:
        name = setup.scene.names[t]
        out[f"aa_move_{name}"] = float(aa_move(rec.poses[subject], rec.poses[t]))
        out[f"aa_look_{name}"] = float(aa_look(rec.poses[subject], rec.poses[t]))
        if other is not None:
            out[f"ja_{name}"] = float(joint_attention(rec.poses[subject], rec.poses[other], rec.poses[t]))
    return out
