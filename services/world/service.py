"""The world service: the authority on the scene and the clock.

Each tick it applies the scripted events, publishes the ground truth, gathers
the agents' moves and applies them (a blocked move leaves the mover in place,
and the next state says so).  Lockstep: a tick ends when every live agent has
moved or the deadline passes.  Real time: a tick lasts a fixed period.  A
missing or late agent stays where it is.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import MoveMsg, WorldState
from pcm_lib.moves import MoveSet
from pcm_lib.scenario import Setup
from pcm_lib.world import World

from ..base import Service
from ..bus import Bus


class WorldService(Service):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, initial: np.ndarray, clock: str = "lockstep",
                 deadline_s: float = 10.0, period_s: float = 0.5, start_timeout_s: float = 20.0):
        super().__init__(bus, run_id, "world")
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"unknown clock {clock!r}")
        self.setup = setup
        self.world = World(setup.scene, initial, setup.events)
        self.moves = MoveSet.from_params(setup.scene.params)
        self.agents = list(setup.scene.names[: setup.scene.n_agents])
        self.clock, self.deadline_s, self.period_s, self.start_timeout_s = clock, deadline_s, period_s, start_timeout_s
        self.live: set[str] = set()
        self._tokens: dict[str, int] = {}
        self.pending: dict[str, str] = {}
        self.tick = -1
        self.ticks_done = 0
        self.late = 0
        self._arrived = asyncio.Event()
        self.history: list[dict] = []

    def _on_alive(self, key: str, alive: bool) -> None:
        # count tokens: a restarted process may announce before its dead predecessor's token is gone
        name = key.rsplit("/", 1)[-1]
        self._tokens[name] = max(0, self._tokens.get(name, 0) + (1 if alive else -1))
        (self.live.add if self._tokens[name] else self.live.discard)(name)
        self._arrived.set()

    def _on_move(self, key: str, msg: MoveMsg) -> None:
        who = topics.agent_of(key)
        if msg.agent != who or msg.sender != who or who not in self.agents:
            self.reject(MoveMsg.SCHEMA, f"move on {key} claims agent {msg.agent!r} / sender {msg.sender!r}")
            return
        if msg.move not in self.moves.names:
            self.reject(MoveMsg.SCHEMA, f"unknown move {msg.move!r} from {who}")
            return
        if msg.tick != self.tick:
            self.late += 1
            self.log.info("ignoring move of %s for tick %d during tick %d", who, msg.tick, self.tick)
            return
        self.pending[who] = msg.move
        self._arrived.set()

    async def _wait_for(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not predicate():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self._arrived.clear()
            try:
                await asyncio.wait_for(self._arrived.wait(), left)
            except asyncio.TimeoutError:
                return predicate()
        return True

    async def run(self) -> int:
        """Play every iteration; returns the number of ticks completed."""
        self.watch()
        needed = set(self.agents) | {"perception"}
        if not await self._wait_for(lambda: needed <= self.live, self.start_timeout_s):
            self.log.warning("starting without %s", sorted(needed - self.live))
        acted: list[str] = []
        blocked: list[str] = []
        for t in range(self.setup.iterations):
            self.tick = t
            fired = self.world.apply_events(t)
            held = sorted(self.setup.scene.names[i] for i in self.world.held(t))
            state = WorldState.make(
                run_id=self.run_id, tick=t, sender=self.name,
                poses={n: tuple(map(float, p)) for n, p in zip(self.setup.scene.names, self.world.poses)},
                held=held, acted=acted, blocked=blocked, events=[ev.action for ev in fired],
            )
            self.pending = {}
            self.publish(topics.world_state(self.run_id), state)
            start = time.monotonic()
            if self.clock == "lockstep":
                await self._wait_for(lambda: {a for a in self.agents if a in self.live} <= set(self.pending),
                                     self.deadline_s)
            else:
                await asyncio.sleep(self.period_s)
            moves = dict(self.pending)
            self.tick = t + 1  # anything arriving now is late
            acted, blocked = [], []
            for i, name in enumerate(self.agents):
                if name in moves:
                    acted.append(name)
                    if self.world.apply_move(i, self.moves.index(moves[name])).blocked:
                        blocked.append(name)
            self.history.append({"tick": t, "moves": moves, "live": sorted(self.live),
                                 "wait_s": time.monotonic() - start})
            self.ticks_done = t + 1
        final = WorldState.make(
            run_id=self.run_id, tick=self.setup.iterations, sender=self.name,
            poses={n: tuple(map(float, p)) for n, p in zip(self.setup.scene.names, self.world.poses)},
            acted=acted, blocked=blocked, done=True,
        )
        self.publish(topics.world_state(self.run_id), final)
        self.status("done", self.ticks_done, f"late moves: {self.late}")
        return self.ticks_done

    def watch(self) -> None:
        self.on(topics.all_moves(self.run_id), MoveMsg, self._on_move)
        self.bus.watch_alive(topics.all_alive(self.run_id), self._on_alive)
        self.announce()
