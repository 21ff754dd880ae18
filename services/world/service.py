"""The world service: the authority on the scene and the clock.

Each tick it applies the scripted events, publishes the ground truth, gathers
the agents' moves and applies them (a blocked move leaves the mover in place,
and the next state says so).  Lockstep: a tick ends when every agent of the
run has moved and every service it relies on (perception, the recorder, the
gateways) is live, or when the deadline passes; while a person's page is not
yet open (its service's status is 'waiting') the deadline does not run.  An
agent whose process is down is still waited for: its restarted process
resumes from its checkpoint and decides the tick.  Real time: a tick lasts a
fixed period.  A missing or late agent stays where it is; the next state lists
who acted (``acted``) and the move it applied of each (``moves``), and which
services the world waited for in vain (``down``).

When a service (re)joins during the run, the world publishes the current
state again: a restarted perception, agent or recorder gets the tick it joined
in (perception answers a repeated state with the same observations).

Physical bodies (robots behind a gateway) are moved by ``physical.PhysicalAgents``:
their pose is measured, their move is sent to their gateway and the tick ends
when it is done or has failed; while the run lasts the world sends a heartbeat,
whose silence stops the robots.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import MoveMsg, Status, WorldState
from pcm_lib.scenario import Setup
from pcm_lib.world import TickStart, World

from ..runtime.base import Service, wait_until
from ..runtime.bus import Bus
from .physical import PhysicalAgents


class WorldService(Service):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, initial: np.ndarray, clock: str = "lockstep",
                 deadline_s: float = 10.0, period_s: float = 0.5, start_timeout_s: float = 20.0,
                 physical: tuple[str, ...] = (), move_timeout_s: float = 15.0, heartbeat_s: float = 0.03,
                 stop_after_s: float = 0.15, start_sigma_m: float = 0.02,
                 services: tuple[str, ...] = ("perception",)):
        """``services``: the services besides the agents and gateways that each tick waits for."""
        super().__init__(bus, run_id, "world")
        if clock not in ("lockstep", "realtime"):
            raise ValueError(f"unknown clock {clock!r}")
        self.setup = setup
        self.world = World(setup.scene, initial, setup.events, setup.iterations)
        self.moves = self.world.moves
        self.agents = list(setup.scene.names[: setup.scene.n_agents])
        self.clock, self.deadline_s, self.period_s, self.start_timeout_s = clock, deadline_s, period_s, start_timeout_s
        self.live: set[str] = set()
        self._tokens: dict[str, int] = {}
        self.pending: dict[str, str] = {}
        self.state: WorldState | None = None  # the current tick's state, published again on a rejoin
        self.republished = 0
        self.waiting_person: set[str] = set()  # agents whose person has not opened their page yet
        self.tick = -1
        self.ticks_done = 0
        self.late = 0
        self._arrived = asyncio.Event()
        self.history: list[dict] = []
        self.robots = PhysicalAgents(self, self.world, self.agents, tuple(physical), self._arrived, heartbeat_s,
                                     stop_after_s, move_timeout_s, start_sigma_m)
        self.services = tuple(services) + tuple(topics.gateway(b) for b in self.robots.names)

    # -- the wire ---------------------------------------------------------------------------------
    def watch(self) -> None:
        self.on(topics.all_moves(self.run_id), MoveMsg, self._on_move)
        self.on(f"{topics.root(self.run_id)}/status/*", Status, self._on_status)
        self.robots.watch()
        self.bus.watch_alive(topics.all_alive(self.run_id), self._on_alive)
        self.announce()

    def _publish_state(self, state: WorldState) -> None:
        self.state = state
        self.publish(topics.world_state(self.run_id), state)

    def _on_alive(self, key: str, alive: bool) -> None:
        # count tokens: a restarted process may announce before its dead predecessor's token is gone
        name = key.rsplit("/", 1)[-1]
        self._tokens[name] = max(0, self._tokens.get(name, 0) + (1 if alive else -1))
        (self.live.add if self._tokens[name] else self.live.discard)(name)
        if alive and self.state is not None and (name in self.agents or name in self.services or name == "recorder"):
            self.log.info("%s joined during tick %d: publishing its state again", name, self.state.tick)
            self.republished += 1
            self.publish(topics.world_state(self.run_id), self.state)
        self._arrived.set()

    def _on_move(self, key: str, msg: MoveMsg) -> None:
        who = topics.agent_of(key)
        if msg.agent != who or msg.sender != who or who not in self.agents:
            self.reject(MoveMsg.SCHEMA, f"move on {key} claims agent {msg.agent!r} / sender {msg.sender!r}")
            return
        if msg.move not in self.moves.names:
            self.reject(MoveMsg.SCHEMA, f"unknown move {msg.move!r} from {who}")
            return
        if msg.tick < self.tick and msg.tick < len(self.history) and self.history[msg.tick]["moves"].get(who) == msg.move:
            return  # said again after a rejoin: the move already applied
        if msg.tick != self.tick:
            self.late += 1
            self.log.info("ignoring move of %s for tick %d during tick %d", who, msg.tick, self.tick)
            return
        self.pending[who] = msg.move
        self._arrived.set()

    def _on_status(self, key: str, msg: Status) -> None:
        # a person's page not yet opened: 'waiting' until its service says otherwise
        if msg.service in self.agents and msg.sender == msg.service == key.rsplit("/", 1)[-1]:
            (self.waiting_person.add if msg.state == "waiting" else self.waiting_person.discard)(msg.service)
            self._arrived.set()

    # -- the waiting ------------------------------------------------------------------------------
    async def _wait_for(self, predicate, timeout: float) -> bool:
        return await wait_until(predicate, self._arrived, timeout)

    def _tick_complete(self) -> bool:
        """Lockstep: every agent of the run has moved and every awaited service is live."""
        return all(a in self.pending for a in self.agents) and all(s in self.live for s in self.services)

    async def _lockstep_wait(self) -> None:
        """The tick complete (``_tick_complete``), up to the deadline; the deadline starts once no live agent
        waits for its person."""
        held = lambda: not self._tick_complete() and bool(self.waiting_person & self.live)
        if await self._wait_for(lambda: self._tick_complete() or held(), self.deadline_s) and held():
            while held():
                self._arrived.clear()
                await self._arrived.wait()
            await self._wait_for(self._tick_complete, self.deadline_s)

    async def _wait_tick(self, t: int) -> tuple[dict[str, str], list[str], list[str]]:
        """The moves of tick ``t`` the clock lets in: (moves, services down, agents missing)."""
        if self.clock == "lockstep":
            await self._lockstep_wait()
        else:
            await asyncio.sleep(self.period_s)
        moves = dict(self.pending)
        down = [s for s in self.services if s not in self.live]
        missing = [a for a in self.agents if a not in moves]
        if missing or down:
            self.log.warning("tick %d ended without %s", t, ", ".join(
                [f"the move of {a}" for a in missing] + [f"{s} (down)" for s in down]))
        return moves, down, missing

    # -- the run ----------------------------------------------------------------------------------
    async def run(self) -> int:
        """Play every iteration (``ticks_done`` counts those completed); exit code 0."""
        self.watch()
        needed = set(self.agents) | set(self.services)
        if not await self._wait_for(lambda: needed <= self.live, self.start_timeout_s):
            self.log.warning("starting without %s", sorted(needed - self.live))
        lost = await self.robots.start(lambda: self.tick, self.start_timeout_s)
        if lost:
            self.status("failed", -1, f"robots not localised: {lost}")
            raise RuntimeError(f"no localised pose from the robot of {', '.join(lost)}: "
                               "is its gateway up, and does its camera see the markers?")
        try:
            await self._play()
        finally:
            self.robots.stop(self.tick, "run finished")
        return 0

    def _state(self, now: TickStart, applied: dict[str, str], blocked: list[str], down: list[str]) -> WorldState:
        """The ground truth of the tick ``now`` opened (the final one, ``done``, once the run is over);
        ``applied``: the previous tick's moves applied, by the agents that acted, in agent order."""
        names = self.setup.scene.names
        return WorldState.make(
            run_id=self.run_id, tick=now.tick, sender=self.name,
            poses={n: tuple(map(float, p)) for n, p in zip(names, self.world.poses)},
            held=sorted(names[i] for i in now.held), acted=list(applied), moves=applied, blocked=blocked, down=down,
            events=list(now.events), done=now.over)

    async def _play(self) -> int:
        applied: dict[str, str] = {}
        blocked: list[str] = []
        down: list[str] = []
        now = self.world.reset()
        while not now.over:
            t = self.tick = now.tick
            self.robots.take_poses()
            self.robots.warn_scripted(t)
            state = self._state(now, applied, blocked, down)
            self.pending = {}
            self._publish_state(state)
            start = time.monotonic()
            moves, down, missing = await self._wait_tick(t)
            self.tick = t + 1  # anything arriving now is late
            now, acted, blocked = await self.robots.step(moves, t)
            applied = {a: moves[a] for a in acted}
            self.history.append({"tick": t, "moves": moves, "live": sorted(self.live), "missing": missing,
                                 "down": down, "wait_s": time.monotonic() - start})
            self.ticks_done = t + 1
        self._publish_state(self._state(now, applied, blocked, down))
        self.status("done", self.ticks_done, f"late moves: {self.late}; states published again: {self.republished}")
        return self.ticks_done
