"""The perception service: from ground truth to what each agent can observe.

For each world state it sends every agent its own pose (as odometry would give
it) and the entities inside its field of view and not hidden behind another
body (``pcm_lib.visibility``).  What an agent cannot see is not sent at all: a
false belief arises because the agent really did not see, never from a flag.
"""

from __future__ import annotations

import asyncio

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import Observation, SightingMsg, WorldState
from pcm_lib.scenario import Setup
from pcm_lib.visibility import Tracks, sightings

from ..base import Service
from ..bus import Bus


class PerceptionService(Service):
    def __init__(self, bus: Bus, run_id: str, setup: Setup):
        super().__init__(bus, run_id, "perception")
        self.setup = setup
        sc = setup.scene
        self.names = list(sc.names)
        self.agents = self.names[: sc.n_agents]
        self.tracks = {a: Tracks.new(sc.n_entities) for a in self.agents}
        self.last_tick = -1
        self.done = asyncio.Event()

    def _on_state(self, key: str, msg: WorldState) -> None:
        if msg.sender != "world":
            self.reject(WorldState.SCHEMA, f"world state from {msg.sender!r}")
            return
        if set(msg.poses) != set(self.names):
            self.reject(WorldState.SCHEMA, f"world state names {sorted(msg.poses)} are not the scene's")
            return
        if msg.tick <= self.last_tick and not msg.done:
            self.reject(WorldState.SCHEMA, f"stale tick {msg.tick} after {self.last_tick}")
            return
        self.last_tick = msg.tick
        poses = np.array([msg.poses[n] for n in self.names], dtype=float)
        sc = self.setup.scene
        for i, agent in enumerate(self.agents):
            if msg.done:
                sights = []
            else:
                sights = sightings(sc, poses, i, self.tracks[agent], self.setup.kinds)
            obs = Observation.make(
                run_id=self.run_id, tick=msg.tick, sender=self.name, agent=agent,
                own_pose=tuple(map(float, poses[i])),
                sightings=[SightingMsg(entity=None if s.entity is None else self.names[s.entity], kind=s.kind,
                                       track=s.track, pose=tuple(map(float, s.pose))) for s in sights],
                hold=agent in msg.held, peers=[a for a in msg.acted if a != agent], done=msg.done,
            )
            self.publish(topics.observation(self.run_id, agent), obs)
        if msg.done:
            self.done.set()

    async def run(self) -> None:
        self.on(topics.world_state(self.run_id), WorldState, self._on_state, forward=True,
                max_tick=self.setup.iterations)
        self.announce()
        await self.done.wait()
        self.status("done", self.last_tick)
