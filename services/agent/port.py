"""An agent's side of the bus, shared by a mind and by a person in its place.

One place decides what an agent may hear (its own observation, the others'
valence), what it rejects (observations for someone else, impostors' valence,
sightings of unknown entities) and what it says (a valence, then a move).
"""

from __future__ import annotations

import asyncio

import numpy as np

from pcm_lib import topics
from pcm_lib.beliefs import Sighting
from pcm_lib.messages import MoveMsg, Observation, ValenceMsg
from pcm_lib.scenario import Setup

from ..runtime.base import Service
from ..runtime.bus import Bus


class AgentPort(Service):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, agent: str):
        super().__init__(bus, run_id, agent)
        sc = setup.scene
        self.setup = setup
        self.index = sc.names.index(agent) if agent in sc.names else -1
        if not 0 <= self.index < sc.n_agents:
            raise ValueError(f"{agent!r} is not an agent of {setup.scenario}")
        self.names = list(sc.names)
        self.others = [a for a in self.names[: sc.n_agents] if a != agent]
        self.queue: asyncio.Queue[Observation] = asyncio.Queue()

    def declare(self) -> None:
        """Subscribe to exactly ``topics.agent_subscriptions``, then announce liveliness."""
        for key in topics.agent_subscriptions(self.run_id, self.name):
            if key.endswith("/observation"):
                self.on(key, Observation, self._on_observation, forward=True, max_tick=self.setup.iterations)
            else:
                self.on(key, ValenceMsg, self._on_valence)
        self.announce()

    def _on_observation(self, key: str, msg: Observation) -> None:
        if msg.agent != self.name or msg.sender != "perception":
            self.reject(Observation.SCHEMA, f"observation for {msg.agent!r} from {msg.sender!r} on {key}")
        elif any(s.entity is not None and s.entity not in self.names for s in msg.sightings):
            self.reject(Observation.SCHEMA, "sighting of an unknown entity")
        elif any(s.entity is None and (s.kind is None or s.track is None) for s in msg.sightings):
            self.reject(Observation.SCHEMA, "anonymous sighting without kind and track")
        else:
            self.queue.put_nowait(msg)

    def _on_valence(self, key: str, msg: ValenceMsg) -> None:
        who = topics.agent_of(key)
        if who == self.name:
            return
        if msg.agent != who or msg.sender != who or who not in self.others:
            self.reject(ValenceMsg.SCHEMA, f"valence on {key} claims {msg.agent!r} / sender {msg.sender!r}")
            return
        self.hear(who, msg.tick, msg.valence)

    def hear(self, agent: str, tick: int, valence: float) -> None:
        raise NotImplementedError

    def sightings_of(self, obs: Observation) -> list[Sighting]:
        return [Sighting(np.array(s.pose, dtype=float), None if s.entity is None else self.names.index(s.entity),
                         s.kind, s.track) for s in obs.sightings]

    def action_messages(self, tick: int, move: str, valence: float) -> list[tuple[str, bytes]]:
        """What the world and the others hear from an agent, as (key, payload): its valence, then its move."""
        common = {"run_id": self.run_id, "tick": tick, "sender": self.name, "agent": self.name}
        return [(topics.valence(self.run_id, self.name), ValenceMsg.make(**common, valence=valence).encode()),
                (topics.move(self.run_id, self.name), MoveMsg.make(**common, move=move).encode())]

    def publish_action(self, tick: int, move: str, valence: float) -> None:
        for key, payload in self.action_messages(tick, move, valence):
            self.bus.publish(key, payload)
