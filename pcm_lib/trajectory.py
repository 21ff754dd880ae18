"""A run as data: the ``Trajectory`` of every transport, and ``run(scenario, condition, seed)``.

A ``Trajectory`` holds, per tick, the ground truth at its start (every
entity's pose, who was held, which events fired), each agent's move, valence
and, from its mind, FE and emotion, and how the tick ended (who acted, whose
move was blocked, which service the world waited for in vain).  It is filled
from the bus's messages (``feed``: world states, moves, valences,
diagnostics, as a recording or a live run carries them) or from the pure
loop's ``TickRecord`` (``add``); either way it gives the same tables:
``json_rows`` (trajectory.json), ``rows`` / ``to_pandas`` (one row per
iteration and agent, with the paper's behavioural metrics of that agent
towards the scenario's targets, ``simulation.behaviour_metrics``).

``run`` is the notebook entry point: it resolves the scenario exactly as every
transport of ``pcm run`` does (the same layout stream, the same agents'
seeds) and runs the in-process loop of ``simulation.run``.  pandas is imported
only when a table is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import topics
from .messages import Diagnostics, MessageError, MoveMsg, ValenceMsg, WorldState
from .scenario import ScenarioDef, Setup, build, draw_layout, load_scenario
from .simulation import TickRecord, behaviour_metrics
from .simulation import run as run_loop

#: the layout stream's tag: a run's initial layout is drawn from SeedSequence([seed, LAYOUT_STREAM])
LAYOUT_STREAM = 0x1A70


def layout_rng(seed: int) -> np.random.Generator:
    """The initial layout's own stream, independent of the agents' tie-breaking."""
    return np.random.default_rng(np.random.SeedSequence([seed, LAYOUT_STREAM]))


def pandas():
    """The pandas module, or an ImportError saying how to get it."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("tables need pandas: pip install 'pcm[notebook]' (or pandas)") from None
    return pd


def natural(name: str) -> tuple:
    """Sort key of agent names: agent2 before agent10."""
    stem = name.rstrip("0123456789")
    return (stem, int(name[len(stem):]) if name[len(stem):] else -1)


@dataclass
class AgentTick:
    """One agent at one tick: its move and valence; from its mind's diagnostics, FE, plan FE and emotion.

    A person's agent has no diagnostics (``diagnosed`` False): only what it did and expressed.
    ``heard``: which of its messages of the tick came ("move", "valence", "diagnostics"; a pure
    loop's tick has none): how the tick arrived, not what it holds, so two ticks that hold the
    same compare equal whichever way they were filled.
    """

    move: str | None = None
    valence: float | None = None
    fe: float | None = None
    plan_fe: float | None = None
    e_pos: float | None = None
    e_neg: float | None = None
    diagnosed: bool = False
    heard: set[str] = field(default_factory=set, compare=False)


@dataclass
class Tick:
    """One tick: the ground truth at its start, each agent's part, and how it ended.

    ``poses`` is None while the tick's state has not been heard; ``ended`` once
    the next state has (it says ``acted``, ``blocked`` and ``down``).
    """

    tick: int
    poses: dict[str, tuple[float, float, float]] | None = None
    held: tuple[str, ...] = ()
    events: tuple[str, ...] = ()
    agents: dict[str, AgentTick] = field(default_factory=dict)
    ended: bool = False
    acted: tuple[str, ...] = ()
    blocked: tuple[str, ...] = ()
    down: tuple[str, ...] = ()


_AGENT_SCHEMAS = {"diagnostics": Diagnostics, "move": MoveMsg, "valence": ValenceMsg}
_KINDS = {cls: kind for kind, cls in _AGENT_SCHEMAS.items()}


class Trajectory:
    """Every tick of one run (see the module's docstring).

    ``agents`` and ``entities`` default to the setup's; without either they are
    learned from the messages (agents in natural order).  ``setup`` is needed
    only by ``rows`` (the scenario's targets and names).
    """

    def __init__(self, setup: Setup | None = None, seed: int | None = None, initial: np.ndarray | None = None,
                 agents: list[str] | tuple[str, ...] = (), entities: list[str] | tuple[str, ...] = ()):
        self.setup, self.seed = setup, seed
        self.initial = None if initial is None else np.array(initial, dtype=float)
        names = tuple(setup.scene.names) if setup is not None else ()
        self._agents = list(agents) or list(names[: setup.scene.n_agents] if setup is not None else ())
        self._entities = list(entities) or list(names)
        self._learn = not self._agents
        self.ticks: dict[int, Tick] = {}
        self.run_id: str | None = None
        self.done = False  # the world's final state was heard
        self.length: int | None = None  # the ticks the world played, from its final state
        self.rejected: dict[str, int] = {}  # why -> how many messages ``feed`` dropped for it

    @classmethod
    def of_records(cls, setup: Setup, seed: int, initial: np.ndarray, records) -> "Trajectory":
        """The trajectory of the pure loop's ticks (``simulation.run``, the environment)."""
        traj = cls(setup, seed, initial)
        for rec in records:
            traj.add(rec)
        return traj

    # --- filling ---------------------------------------------------------------------------
    def _tick(self, t: int) -> Tick:
        tk = self.ticks.get(t)
        if tk is None:
            tk = self.ticks[t] = Tick(t)
        return tk

    def _agent(self, t: int, name: str) -> AgentTick:
        if self._learn and name not in self._agents:
            self._agents = sorted([*self._agents, name], key=natural)
        return self._tick(t).agents.setdefault(name, AgentTick())

    def add(self, rec: TickRecord) -> None:
        """One tick of the pure loop: every agent decided and acted."""
        if len(self._entities) != len(rec.poses) or len(self._agents) != len(rec.decisions):
            raise ValueError(f"add: a tick of {len(rec.poses)} entities and {len(rec.decisions)} agents, in a trajectory "
                             f"of {len(self._entities)} and {len(self._agents)} (give it the run's setup)")
        tk = self._tick(rec.tick)
        tk.poses = dict(zip(self._entities, map(tuple, np.asarray(rec.poses, dtype=float).tolist())))
        tk.events = tuple(rec.events)
        tk.held = tuple(self.agents[i] for i in sorted(rec.held))
        for a, d in zip(self.agents, rec.decisions):
            tk.agents[a] = AgentTick(d.move_name, float(d.valence), float(d.fe), float(d.plan_fe), float(d.e_pos),
                                     float(d.e_neg), True)
        tk.ended, tk.acted = True, tuple(self.agents)
        tk.blocked = tuple(a for a, b in zip(self.agents, rec.blocked) if b)
        self.length = max(self.length or 0, rec.tick + 1)

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def decode(self, key: str, payload: bytes | str, schemas: dict | None = None):
        """The message on key ``key``: a world state, or an agent's of one of ``schemas``' kinds (last key
        part -> message class; default move, valence, diagnostics).  None if it is of none of these kinds,
        or if it is rejected (counted in ``rejected`` by why): malformed, speaking for someone else than
        its sender, or of another run than the key's."""
        run = key.split("/")[1] if key.count("/") >= 2 else None
        try:
            if key.endswith("/world/state"):
                msg = WorldState.decode(payload)
                if msg.sender != "world":  # nobody else speaks for the world
                    return self._reject(f"a world state from {msg.sender!r}")
                if msg.run_id != run:
                    return self._reject(f"a world state of run {msg.run_id!r} on {key}")
                return msg
            kind = key.rsplit("/", 1)[-1]
            cls = (_AGENT_SCHEMAS if schemas is None else schemas).get(kind)
            if cls is None:
                return None
            msg = cls.decode(payload)
            if not (msg.agent == msg.sender == topics.agent_of(key)):
                return self._reject(f"a {kind} on {key} from {msg.sender!r} for {msg.agent!r}")
            if msg.run_id != run:
                return self._reject(f"a {kind} of run {msg.run_id!r} on {key}")
            return msg
        except MessageError as exc:
            return self._reject(f"malformed: {exc}")

    def feed(self, key: str, payload: bytes | str) -> bool:
        """One message of the bus on key ``key``; False (nothing kept) if it is none of the trajectory's
        or is rejected (``decode``)."""
        msg = self.decode(key, payload)
        if msg is None:
            return False
        self.add_message(msg)
        return True

    def add_message(self, msg: WorldState | Diagnostics | MoveMsg | ValenceMsg) -> None:
        """A decoded message whose sender has been checked."""
        self.run_id = self.run_id or msg.run_id
        t = msg.tick
        if isinstance(msg, WorldState):
            if t > 0:
                prev = self._tick(t - 1)
                prev.ended, prev.acted, prev.blocked, prev.down = True, tuple(msg.acted), tuple(msg.blocked), \
                    tuple(msg.down)
            if msg.done:
                self.done, self.length = True, t
                return
            tk = self._tick(t)
            tk.poses, tk.held, tk.events = dict(msg.poses), tuple(msg.held), tuple(msg.events)
            if not self._entities:
                self._entities = list(msg.poses)
            return
        at = self._agent(t, msg.agent)
        at.heard.add(_KINDS[type(msg)])
        if isinstance(msg, Diagnostics):
            at.move, at.valence, at.fe, at.plan_fe, at.e_pos, at.e_neg = (
                msg.move, msg.valence, msg.fe, msg.plan_fe, msg.e_pos, msg.e_neg)
            at.diagnosed = True
        elif not at.diagnosed:  # a mind's diagnostics say its move and valence already
            if isinstance(msg, MoveMsg):
                at.move = msg.move
            else:
                at.valence = msg.valence

    # --- reading ---------------------------------------------------------------------------
    @property
    def agents(self) -> list[str]:
        return list(self._agents)

    @property
    def entities(self) -> list[str]:
        return list(self._entities)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._entities)

    def played(self) -> list[Tick]:
        """The ticks whose state was heard, in order."""
        return [self.ticks[t] for t in sorted(self.ticks) if self.ticks[t].poses is not None]

    def __len__(self) -> int:
        return len(self.played())

    @property
    def poses(self) -> np.ndarray:
        """(T, E, 3): each entity's pose at the start of each tick (after scripted events)."""
        ticks = self.played()
        if not ticks:
            return np.zeros((0, len(self._entities), 3))
        return np.array([[tk.poses[n] for n in self._entities] for tk in ticks], dtype=float)

    def _per_agent(self, key: str) -> np.ndarray:
        ticks = self.played()
        return np.array([[getattr(tk.agents.get(a, AgentTick()), key) for a in self._agents] for tk in ticks],
                        dtype=float).reshape(len(ticks), len(self._agents))

    @property
    def fe(self) -> np.ndarray:
        """(T, A): each agent's free energy C_s of its current state at each tick (NaN: none reported)."""
        return self._per_agent("fe")

    @property
    def valence(self) -> np.ndarray:
        """(T, A): the valence each agent expressed at each tick (NaN: none heard)."""
        return self._per_agent("valence")

    @property
    def moves(self) -> list[list[str | None]]:
        """Each tick's move name per agent (None: no move heard)."""
        return [[tk.agents.get(a, AgentTick()).move for a in self._agents] for tk in self.played()]

    def json_row(self, t: int) -> dict:
        """Tick ``t`` as trajectory.json has it: poses of the agents and of every entity, and per agent
        its fe, valence and move (fe None: a person's; None: nothing heard of the agent)."""
        tk = self.ticks[t]
        row = {"tick": t, "poses": {a: list(tk.poses[a]) for a in self._agents},
               "entities": {n: list(p) for n, p in tk.poses.items()}}
        for a in self._agents:
            at = tk.agents.get(a)
            if at is not None and at.diagnosed:
                row[a] = {"fe": at.fe, "valence": at.valence, "move": at.move}
            elif at is not None and at.move is not None:
                row[a] = {"fe": None, "valence": at.valence, "move": at.move}
            else:
                row[a] = None
        return row

    def json_rows(self) -> list[dict]:
        """Every played tick's ``json_row``."""
        return [self.json_row(tk.tick) for tk in self.played()]

    def rows(self) -> list[dict]:
        """One dict per tick and agent: ids, FE, valence, move, pose, blocked and the behavioural metrics."""
        s = self.setup
        if s is None:
            raise ValueError("rows: a trajectory without its run's setup has no targets to measure against")
        ticks, poses = self.played(), self.poses
        targets = {s.scene.names[t]: t for t in s.targets}
        out = []
        index = {n: k for k, n in enumerate(self._entities)}
        per_agent = [behaviour_metrics(poses, index[a], [index[b] for b in self._agents if b != a], targets)
                     if ticks else {} for a in self._agents]
        for k, tk in enumerate(ticks):
            for i, name in enumerate(self._agents):
                at = tk.agents.get(name, AgentTick())
                x, y, th = (float(v) for v in tk.poses[name])
                row = {"situation": s.scenario, "condition": s.condition, "seed": self.seed,
                       "iteration": tk.tick + 1, "tick": tk.tick, "agent": name, "move": at.move,
                       "blocked": name in tk.blocked, "x": x, "y": y, "theta": th, "plan_fe": at.plan_fe,
                       "e_pos": at.e_pos, "e_neg": at.e_neg, "fe": at.fe, "valence": at.valence}
                row.update({m: float(v[k]) for m, v in per_agent[i].items()})  # aa_move_*, aa_look_*, ja_*
                out.append(row)
        return out

    def to_pandas(self):
        """A DataFrame of ``rows()``: one row per iteration (1-based, as in the paper) and agent."""
        return pandas().DataFrame(self.rows())


def run(scenario: str | Path | ScenarioDef, condition: str | None = None, seed: int = 0, planner: str = "fast",
        params: dict | None = None) -> Trajectory:
    """One run of ``scenario`` (a built-in name, a TOML path or a parsed scenario) in ``condition``.

    ``condition`` defaults to the scenario's first; ``params`` override ModelParams
    fields.  The same scenario, condition and seed give the trajectory of
    ``pcm run`` with any transport.
    """
    sc = scenario if isinstance(scenario, ScenarioDef) else load_scenario(scenario)
    setup = build(sc, condition if condition is not None else next(iter(sc.conditions)), params)
    initial = draw_layout(sc, setup.scene, layout_rng(seed))
    return Trajectory.of_records(setup, seed, initial.copy(), run_loop(setup, initial, seed, planner))
