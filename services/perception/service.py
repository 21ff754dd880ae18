"""The perception service: from ground truth to what each agent can observe.

For each world state it sends every agent its own pose (as odometry would give
it) and the entities inside its field of view and not hidden behind another
body (``pcm_lib.visibility``).  What an agent cannot see is not sent at all: a
false belief arises because the agent really did not see, never from a flag.

With a checkpoint file, its state (the look-alikes' tracks and the
observations of the last tick) is saved before they are published, so a
restarted perception resumes where it was.  A world state of the tick it has
already served (the world repeats its state when a service rejoins) is
answered with the same observations again, not computed anew.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import Observation, SightingMsg, WorldState
from pcm_lib.scenario import Setup
from pcm_lib.visibility import Tracks, sightings

from ..runtime.base import Service, write_atomic
from ..runtime.bus import Bus


class PerceptionService(Service):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, checkpoint: Path | None = None):
        super().__init__(bus, run_id, "perception")
        self.setup = setup
        sc = setup.scene
        self.names = list(sc.names)
        self.agents = self.names[: sc.n_agents]
        self.tracks = {a: Tracks.new(sc.n_entities) for a in self.agents}
        self.last_tick = -1
        self.last: list[Observation] = []  # what the last tick's state was answered with
        self.checkpoint = checkpoint
        self.checkpoint_failing = False
        self.done = asyncio.Event()
        saved = json.loads(checkpoint.read_text()) if checkpoint is not None and checkpoint.exists() else None
        if saved is not None and saved.get("run_id") != run_id:
            self.log.warning("ignoring %s: a checkpoint of run %r", checkpoint, saved.get("run_id"))
            saved = None
        if saved is not None:
            self.last_tick = int(saved["last_tick"])
            for a, tr in saved["tracks"].items():
                self.tracks[a] = Tracks(np.array(tr["seen"], dtype=bool), np.array(tr["ids"], dtype=int),
                                        int(tr["next_id"]))
            self.last = [Observation.decode(o) for o in saved["observations"]]
            self.log.info("resumed from %s at tick %d", checkpoint, self.last_tick)

    def _save(self) -> None:
        """The checkpoint; a write error (a full disk) is logged once, and once more when writing works again."""
        if self.checkpoint is None:
            return
        try:
            write_atomic(self.checkpoint, json.dumps({
                "run_id": self.run_id, "last_tick": self.last_tick,
                "tracks": {a: {"seen": t.seen.tolist(), "ids": t.ids.tolist(), "next_id": t.next_id}
                           for a, t in self.tracks.items()},
                "observations": [o.encode().decode() for o in self.last]}))
            if self.checkpoint_failing:
                self.checkpoint_failing = False
                self.log.warning("tick %d: checkpoint %s written again", self.last_tick, self.checkpoint)
        except OSError as exc:  # perception goes on; a restart would resume from the last checkpoint written
            if not self.checkpoint_failing:
                self.checkpoint_failing = True
                self.log.error("tick %d: checkpoint %s not written: %s (perception goes on; said once until it "
                               "is written again)", self.last_tick, self.checkpoint, exc.strerror or exc)

    def _on_state(self, key: str, msg: WorldState) -> None:
        if msg.sender != "world":
            self.reject(WorldState.SCHEMA, f"world state from {msg.sender!r}")
            return
        if set(msg.poses) != set(self.names):
            self.reject(WorldState.SCHEMA, f"world state names {sorted(msg.poses)} are not the scene's")
            return
        if msg.tick < self.last_tick:
            self.reject(WorldState.SCHEMA, f"stale tick {msg.tick} after {self.last_tick}")
            return
        if msg.tick > self.last_tick or not self.last:
            self.last = self._observe(msg)
            self.last_tick = msg.tick
            self._save()  # before publishing: a restart answers this tick with the same observations
        for obs in self.last:
            self.publish(topics.observation(self.run_id, obs.agent), obs)
        if msg.done:
            self.done.set()

    def _observe(self, msg: WorldState) -> list[Observation]:
        poses = np.array([msg.poses[n] for n in self.names], dtype=float)
        sc = self.setup.scene
        out = []
        for i, agent in enumerate(self.agents):
            sights = [] if msg.done else sightings(sc, poses, i, self.tracks[agent], self.setup.kinds)
            out.append(Observation.make(
                run_id=self.run_id, tick=msg.tick, sender=self.name, agent=agent,
                own_pose=tuple(map(float, poses[i])),
                sightings=[SightingMsg(entity=None if s.entity is None else self.names[s.entity], kind=s.kind,
                                       track=s.track, pose=tuple(map(float, s.pose))) for s in sights],
                hold=agent in msg.held, peers=[a for a in msg.acted if a != agent], done=msg.done,
            ))
        return out

    async def run(self) -> int:
        self.on(topics.world_state(self.run_id), WorldState, self._on_state, forward=True,
                max_tick=self.setup.iterations)
        self.announce()
        await self.done.wait()
        self.status("done", self.last_tick)
        return 0
