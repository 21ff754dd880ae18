"""The scene as physics: bodies that moves displace, block, and scripted events.

Pure rules, used in-process and by the world service alike (Algorithm 3's
``updateEntitiesPositions``: 'the execution of a in the external ambient world
could succeed or fail').  Agents' moves are applied one agent after another in
index order, each checked against the bodies where they stand at that moment.
"""

from __future__ import annotations

from dataclasses import dataclass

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


class World:
    """Ground truth: where every body is."""

    def __init__(self, scene: Scene, poses: np.ndarray, events: tuple[SceneEvent, ...] = ()):
        self.scene = scene
        self.initial = np.array(poses, dtype=float)
        self.poses = self.initial.copy()
        self.events = tuple(sorted(events, key=lambda ev: ev.at))
        self.moves = MoveSet.from_params(scene.params)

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
        """Where ``move`` would take ``agent`` now (blocked or not), leaving the world as it is."""
        sc = self.scene
        others = [i for i in range(sc.n_entities) if i != agent]
        cand = resolve_moves(
            self.poses[agent], self.moves.forward_m[move : move + 1], self.moves.turn_rad[move : move + 1],
            sc.radii[agent], self.poses[others, :2], sc.radii[others],
        )[0]
        # resolve_moves keeps the exact old position of a blocked translation
        was_blocked = bool(self.moves.forward_m[move] != 0 and np.array_equal(cand[:2], self.poses[agent, :2]))
        return MoveOutcome(move, cand.copy(), was_blocked)
