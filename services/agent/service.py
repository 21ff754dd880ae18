"""The agent service: one process, one mind.

It hears only its own observations and the valence the others express; it
publishes its move, its valence, and diagnostics that only recorders read.  Its
beliefs are checkpointed after every tick, so a restarted agent rejoins with
what it last knew.
"""

from __future__ import annotations

import asyncio
import json
import os
import time
from pathlib import Path

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, Observation
from pcm_lib.mind import Mind, mind_state, restore_mind
from pcm_lib.scenario import Setup
from pcm_lib.simulation import agent_seeds

from ..bus import Bus
from .port import AgentPort


def write_atomic(path: Path, text: str) -> None:
    """``path`` holds ``text`` whole, or keeps what it held (a temp file, fsync, then os.replace)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


class AgentService(AgentPort):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, agent: str, initial: np.ndarray, seed: int,
                 checkpoint: Path | None = None, valence_timeout_s: float = 5.0, planner: str = "fast"):
        super().__init__(bus, run_id, setup, agent)
        sc = setup.scene
        seeds = agent_seeds(seed, sc.n_agents)
        self.mind = Mind(sc, self.index, setup.specs[self.index], initial, setup.kinds, seeds[self.index], planner)
        self.checkpoint = checkpoint
        self.checkpoint_failing = False
        self.resumed = False
        self.valence_timeout_s = valence_timeout_s
        self.heard: dict[str, dict[int, float]] = {a: {} for a in self.others}
        saved = json.loads(checkpoint.read_text()) if checkpoint is not None and checkpoint.exists() else None
        if saved is not None and saved.get("run_id") != run_id:
            self.log.warning("ignoring %s: a checkpoint of run %r", checkpoint, saved.get("run_id"))
            saved = None
        if saved is not None:
            restore_mind(self.mind, saved["mind"])
            for a, v in saved["heard"].items():
                self.heard[a] = {int(t): float(x) for t, x in v.items()}
            self.resumed = True
            self.log.info("resumed from %s at tick %d", checkpoint, self.mind.tick)
        self.first_tick: int | None = None  # valences published before we listened cannot be awaited
        self._valence_arrived = asyncio.Event()
        self.decisions = 0

    def hear(self, agent: str, tick: int, valence: float) -> None:
        self.heard[agent][tick] = valence
        self._valence_arrived.set()

    def _heard_at(self, agent: str, tick: int) -> float:
        """The valence ``agent`` expressed at ``tick``, else its latest before, else 0 (Table 2)."""
        known = self.heard[agent]
        if tick in known:
            return known[tick]
        earlier = [t for t in known if t < tick]
        return known[max(earlier)] if earlier else 0.0

    async def _await_valences(self, peers: list[str], tick: int) -> None:
        end = time.monotonic() + self.valence_timeout_s
        while any(tick not in self.heard.get(p, {}) for p in peers):
            left = end - time.monotonic()
            if left <= 0:
                self.log.warning("tick %d: no valence from %s", tick + 1,
                                 [p for p in peers if tick not in self.heard.get(p, {})])
                return
            self._valence_arrived.clear()
            try:
                await asyncio.wait_for(self._valence_arrived.wait(), left)
            except asyncio.TimeoutError:
                return

    def act(self, obs: Observation) -> None:
        t = obs.tick
        sights = self.sightings_of(obs)
        heard = {self.names.index(a): self._heard_at(a, t - 1) for a in self.others}
        d = self.mind.step(t, np.array(obs.own_pose, dtype=float), sights, heard, hold=obs.hold)
        self.publish_action(t, d.move_name, d.valence)
        common = {"run_id": self.run_id, "tick": t, "sender": self.name, "agent": self.name}
        own = self.mind.beliefs.own.poses
        self.publish(topics.diagnostics(self.run_id, self.name), Diagnostics.make(
            **common, fe=d.fe, plan_fe=d.plan_fe, valence=d.valence, e_pos=d.e_pos, e_neg=d.e_neg, move=d.move_name,
            mu=d.mu.tolist(), sigma=d.sigma.tolist(), prefs=d.prefs.tolist(),
            believed={n: tuple(map(float, p)) for n, p in zip(self.names, own)},
            heard={self.names[j]: float(v) for j, v in heard.items()}))
        if self.checkpoint is not None:
            latest = {a: {str(t): v[t] for t in sorted(v)[-2:]} for a, v in self.heard.items()}
            try:
                write_atomic(self.checkpoint, json.dumps({"run_id": self.run_id, "mind": mind_state(self.mind),
                                                          "heard": latest}))
                if self.checkpoint_failing:
                    self.checkpoint_failing = False
                    self.log.warning("tick %d: checkpoint %s written again", t, self.checkpoint)
            except OSError as exc:  # the move is out; a restart would resume from the last checkpoint written
                if not self.checkpoint_failing:
                    self.checkpoint_failing = True
                    self.log.error("tick %d: checkpoint %s not written: %s (the agent goes on; said once until it "
                                   "is written again)", t, self.checkpoint, exc.strerror or exc)
        self.decisions += 1

    async def run(self) -> None:
        self.declare()
        while True:
            obs = await self.queue.get()
            if obs.done:
                break
            if obs.tick <= self.mind.tick:
                continue  # already acted on it before a restart
            if self.first_tick is None:
                self.first_tick = obs.tick
            else:
                await self._await_valences(obs.peers, obs.tick - 1)
            self.act(obs)
        self.status("done", self.mind.tick)
