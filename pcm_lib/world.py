"""The scene as physics: bodies that moves displace, block, and scripted events.

Pure rules, used by every loop alike: the in-process loop (``simulation.run``),
the PettingZoo environment and the world service all drive ``World.reset`` and
``World.step``, in the manner of PettingZoo's ``ParallelEnv`` (Algorithm 3's
``updateEntitiesPositions``: 'the execution of a in the external ambient world
could succeed or fail').  A step applies the agents' moves one agent after
another in index order, each checked against the bodies where they stand at
that moment, then opens the next tick: its scripted events fire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .moves import MoveSet, resolve_moves
from .perspective import Scene


@dataclass(frozen=True)
class SceneEvent:
    """A scripted event, applied at the start of tick ``at``.

    swap: two entities exchange places (Situation 4); reset: entities go back to
    their initial poses; turn: entities turn by ``angle_rad``; hold: the agents
    stay in place for ``duration`` ticks (the first 3 iterations; Situation 4's
    'turned around for a short amount of time').
    """

    at: int
    action: str  # "swap" | "reset" | "turn" | "hold"
    entities: tuple[int, ...]
    angle_rad: float = 0.0
    duration: int = 0

    def __post_init__(self) -> None:
        if self.action not in ("swap", "reset", "turn", "hold"):
            raise ValueError(f"unknown event action {self.action!r}")
        if self.action == "swap" and len(self.entities) != 2:
            raise ValueError("a swap exchanges exactly two entities")


@dataclass(frozen=True)
class MoveOutcome:
    requested: int
    pose: np.ndarray
    blocked: bool


@dataclass(frozen=True)
class TickStart:
    """The scene at the start of a tick, after its scripted events: what the agents act on.

    ``poses`` (E, 3) is a copy; ``held``: the agents (indices) the scene keeps in
    place during the tick; ``events``: the actions of the events that fired.
    ``over``: the run's last tick has been played (no event fires, nobody is held).
    """

    tick: int
    poses: np.ndarray
    held: frozenset[int] = frozenset()
    events: tuple[str, ...] = ()
    over: bool = False


@dataclass(frozen=True)
class StepResult:
    """What one ``World.step`` did: the moves applied, the blocked ones, and the tick it opened."""

    acted: tuple[str, ...]  # agents whose move was applied, in index order
    blocked: tuple[str, ...]  # those whose translation was blocked (they kept their position)
    next: TickStart = field(repr=False)


class World:
    """Ground truth: where every body is, and the tick being played.

    ``iterations``: the run's length; after its last tick a step fires no event
    (None: the events of every tick fire).
    """

    def __init__(self, scene: Scene, poses: np.ndarray, events: tuple[SceneEvent, ...] = (),
                 iterations: int | None = None):
        self.scene = scene
        self.initial = np.array(poses, dtype=float)
        self.poses = self.initial.copy()
        self.events = tuple(sorted(events, key=lambda ev: ev.at))
        self.moves = MoveSet.from_params(scene.params)
        self.iterations = iterations
        self.agents = tuple(scene.names[: scene.n_agents])
        self.tick = 0
        # per move and per agent, what resolve_move hands to the move rules
        self._forwards, self._turns = self.moves.forward_m.tolist(), self.moves.turn_rad.tolist()
        self._translates = [bool(f != 0) for f in self.moves.forward_m]
        self._still = [bool(f == 0 and t == 0) for f, t in zip(self.moves.forward_m, self.moves.turn_rad)]
        self._others = [[o for o in range(scene.n_entities) if o != a] for a in range(scene.n_agents)]
        self._radii = scene.radii.tolist()

    def reset(self) -> TickStart:
        """Every body back to its initial pose; tick 0 opens (its events fire)."""
        self.poses = self.initial.copy()
        return self._open(0)

    def step(self, moves: Mapping[str, int | str]) -> StepResult:
        """Play the current tick: each agent's move (an index or a name into the move set), then open the next.

        Moves are applied in the agents' index order, each against the bodies
        where they stand at that moment; an agent without a move stays.  Then
        the tick advances and, unless the run is over, its scripted events fire.
        """
        for name in moves:
            if name not in self.agents:
                raise ValueError(f"moves: {name!r} is not an agent of the scene ({', '.join(self.agents)})")
        acted, blocked = [], []
        for i, name in enumerate(self.agents):
            if name not in moves:
                continue
            m = moves[name]
            acted.append(name)
            if self.apply_move(i, self.moves.index(m) if isinstance(m, str) else int(m)).blocked:
                blocked.append(name)
        return StepResult(tuple(acted), tuple(blocked), self._open(self.tick + 1))

    def _open(self, tick: int) -> TickStart:
        self.tick = tick
        if self.iterations is not None and tick >= self.iterations:
            return TickStart(tick, self.poses.copy(), over=True)
        fired = self.apply_events(tick)
        return TickStart(tick, self.poses.copy(), frozenset(self.held(tick)), tuple(ev.action for ev in fired))

    def apply_events(self, tick: int) -> list[SceneEvent]:
        fired = [ev for ev in self.events if ev.at == tick]
        for ev in fired:
            if ev.action == "swap":
                i, j = ev.entities
                self.poses[[i, j], :2] = self.poses[[j, i], :2]
            elif ev.action == "reset":
                for i in ev.entities:
                    self.poses[i] = self.initial[i]
            elif ev.action == "turn":
                for i in ev.entities:
                    self.poses[i, 2] += ev.angle_rad
        return fired

    def held(self, tick: int) -> set[int]:
        """Agents the scene keeps in place during ``tick``."""
        out: set[int] = set()
        for ev in self.events:
            if ev.action == "hold" and ev.at <= tick < ev.at + ev.duration:
                out.update(ev.entities)
        return out

    def apply_move(self, agent: int, move: int) -> MoveOutcome:
        out = self.resolve_move(agent, move)
        self.poses[agent] = out.pose
        return out

    def resolve_move(self, agent: int, move: int) -> MoveOutcome:
        """Where ``move`` would take ``agent`` now (blocked or not), leaving the world as it is.

        ``resolve_moves`` for one pose and one move, as ``apply_moves`` then
        ``blocked`` (``resolve_move_reference`` is the plain call), in
        floats: the same operations.  A move
        without translation is never blocked (``blocked`` stops only a move
        that closes in on a body); one without a turn either adds zeros, which
        leave a finite pose with no zero coordinate as it is.
        """
        pose = self.poses[agent]
        if self._still[move] and all(v != 0.0 and math.isfinite(v) for v in pose.tolist()):
            return MoveOutcome(move, pose.copy(), False)
        x, y, theta = pose.tolist()
        theta = theta + self._turns[move]  # as apply_moves, on one pose: numpy's cos and sin, IEEE products and sums
        fwd_m = self._forwards[move]
        nx, ny = float(x + fwd_m * np.cos(theta)), float(y + fwd_m * np.sin(theta))
        if not self._translates[move]:
            return MoveOutcome(move, np.array([nx, ny, theta]), False)
        # moves.blocked in floats: the same differences, squares, sums and comparisons
        radius, stop, poses = self._radii[agent], False, self.poses.tolist()
        for o in self._others[agent]:
            ox, oy = poses[o][:2]
            new_d2 = (nx - ox) * (nx - ox) + (ny - oy) * (ny - oy)
            limit = radius + self._radii[o]
            if new_d2 < limit * limit and new_d2 < (x - ox) * (x - ox) + (y - oy) * (y - oy):
                stop = True
                break
        if stop:
            nx, ny = x, y
        return MoveOutcome(move, np.array([nx, ny, theta]), stop or (nx == x and ny == y))

    def resolve_move_reference(self, agent: int, move: int) -> MoveOutcome:
        """``resolve_move`` by ``resolve_moves`` for every move: the oracle of its shortcut."""
        sc = self.scene
        others = [i for i in range(sc.n_entities) if i != agent]
        cand = resolve_moves(
            self.poses[agent], self.moves.forward_m[move : move + 1], self.moves.turn_rad[move : move + 1],
            sc.radii[agent], self.poses[others, :2], sc.radii[others],
        )[0]
        # resolve_moves keeps the exact old position of a blocked translation
        was_blocked = bool(self.moves.forward_m[move] != 0 and np.array_equal(cand[:2], self.poses[agent, :2]))
        return MoveOutcome(move, cand.copy(), was_blocked)
