"""The agent service: one process, one mind.

It hears only its own observations and the valence the others express; it
publishes its diagnostics and its mind (the imagined path, the first moves' FE,
the attributed worlds and preferences: ``pcm.Mind``), which only recorders, the
launcher, the view and ``pcm explain`` read, then its valence and its move.  The
record goes first: the world never applies a move of a live agent whose record of
the tick has not gone out before it.  Both records carry the digest of the
parameters the mind was launched with (``identity.mind_digest``).

Restart means resume: after each decision, and before saying anything, the
agent writes a checkpoint holding its whole mind (beliefs, attributed models,
preferences, tie-breaking generator), the valences it heard and what it is
about to say.  A restarted agent resumes from it; when it receives again the
observation of a tick it has already decided (the world and perception repeat
the current tick when a service rejoins), it says again what it said then: its
diagnostics, its mind, its last two valences and its move.  A resumed agent
says it again on its first observation, whatever its tick: what it had said
before it died is unknown to it.  So a peer that lost a valence, the world that
lost a move, a recorder that lost a mind's record and a restarted recorder all
get them, and a restarted agent decides exactly as the undisturbed one would have.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, MindMsg, Observation
from pcm_lib.mind import Mind, imagination, mind_state, restore_mind
from pcm_lib.scenario import Setup
from pcm_lib.simulation import agent_seeds

from ..runtime.base import wait_until, write_atomic
from ..runtime.bus import Bus
from .identity import mind_digest
from .port import AgentPort


class AgentService(AgentPort):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, agent: str, initial: np.ndarray, seed: int,
                 checkpoint: Path | None = None, valence_timeout_s: float = 5.0, planner: str = "fast"):
        super().__init__(bus, run_id, setup, agent)
        sc = setup.scene
        seeds = agent_seeds(seed, sc.n_agents)
        self.mind = Mind(sc, self.index, setup.specs[self.index], initial, setup.kinds, seeds[self.index], planner)
        self.digest = mind_digest(setup, agent, initial, seed, planner)
        self.checkpoint = checkpoint
        self.checkpoint_failing = False
        self.valence_timeout_s = valence_timeout_s
        self.heard: dict[str, dict[int, float]] = {a: {} for a in self.others}
        self.said: list[tuple[str, bytes]] = []  # (key, payload) of the last decision, in the order said
        self.valences_said: dict[int, bytes] = {}  # own valences of the last two ticks
        saved = json.loads(checkpoint.read_text()) if checkpoint is not None and checkpoint.exists() else None
        if saved is not None and saved.get("run_id") != run_id:
            self.log.warning("ignoring %s: a checkpoint of run %r", checkpoint, saved.get("run_id"))
            saved = None
        if saved is not None:
            restore_mind(self.mind, saved["mind"])
            for a, v in saved["heard"].items():
                self.heard[a] = {int(t): float(x) for t, x in v.items()}
            self.said = [(k, p.encode()) for k, p in saved.get("said", [])]
            self.valences_said = {int(t): p.encode() for t, p in saved.get("valences_said", {}).items()}
            self.log.info("resumed from %s at tick %d", checkpoint, self.mind.tick)
        # a resumed agent cannot know how much of its last decision went out before it died: it says it all again
        self.unsaid = saved is not None
        self._news = asyncio.Event()

    def hear(self, agent: str, tick: int, valence: float) -> None:
        self.heard[agent][tick] = valence
        self._news.set()

    def _heard_at(self, agent: str, tick: int) -> float:
        """The valence ``agent`` expressed at ``tick``, else its latest before, else 0 (Table 2)."""
        known = self.heard[agent]
        if tick in known:
            return known[tick]
        earlier = [t for t in known if t < tick]
        return known[max(earlier)] if earlier else 0.0

    async def _await_valences(self, peers: list[str], tick: int) -> None:
        """Until each peer's valence of ``tick`` is heard, or is never coming: the peer has spoken a later tick
        (it skipped this one), a newer observation is queued (the world moved on), or the timeout passed."""
        def settled() -> bool:
            return not self.queue.empty() or all(
                any(t >= tick for t in self.heard.get(p, {})) for p in peers)

        if not await wait_until(settled, self._news, self.valence_timeout_s):
            self.log.warning("tick %d: no valence of tick %d from %s", tick + 1, tick,
                             [p for p in peers if tick not in self.heard.get(p, {})])

    def _on_observation(self, key: str, msg: Observation) -> None:
        super()._on_observation(key, msg)
        self._news.set()  # a waiting decision re-checks whether the world moved on

    def act(self, obs: Observation) -> None:
        """Decide the tick, checkpoint, then say it: diagnostics, mind, valence, move."""
        t = obs.tick
        sights = self.sightings_of(obs)
        heard = {self.names.index(a): self._heard_at(a, t - 1) for a in self.others}
        d = self.mind.step(t, np.array(obs.own_pose, dtype=float), sights, heard, hold=obs.hold)
        valence, move = self.action_messages(t, d.move_name, d.valence)
        common = {"run_id": self.run_id, "tick": t, "sender": self.name, "agent": self.name}
        own = self.mind.beliefs.own.poses
        diag = Diagnostics.make(
            **common, fe=d.fe, plan_fe=d.plan_fe, valence=d.valence, e_pos=d.e_pos, e_neg=d.e_neg, move=d.move_name,
            mu=d.mu.tolist(), sigma=d.sigma.tolist(), prefs=d.prefs.tolist(),
            believed={n: tuple(map(float, p)) for n, p in zip(self.names, own)},
            heard={self.names[j]: float(v) for j, v in heard.items()}, mind_digest=self.digest)
        mind = MindMsg.make(**common, **imagination(self.mind, d), mind_digest=self.digest)
        self.said = [(topics.diagnostics(self.run_id, self.name), diag.encode()),
                     (topics.mind(self.run_id, self.name), mind.encode()), valence, move]
        self.valences_said = {k: v for k, v in self.valences_said.items() if k == t - 1} | {t: valence[1]}
        if self.checkpoint is not None:
            latest = {a: {str(t): v[t] for t in sorted(v)[-2:]} for a, v in self.heard.items()}
            try:
                write_atomic(self.checkpoint, json.dumps({
                    "run_id": self.run_id, "mind": mind_state(self.mind), "heard": latest,
                    "said": [(k, p.decode()) for k, p in self.said],
                    "valences_said": {str(k): p.decode() for k, p in self.valences_said.items()}}))
                if self.checkpoint_failing:
                    self.checkpoint_failing = False
                    self.log.warning("tick %d: checkpoint %s written again", t, self.checkpoint)
            except OSError as exc:  # the agent goes on; a restart would resume from the last checkpoint written
                if not self.checkpoint_failing:
                    self.checkpoint_failing = True
                    self.log.error("tick %d: checkpoint %s not written: %s (the agent goes on; said once until it "
                                   "is written again)", t, self.checkpoint, exc.strerror or exc)
        for key, payload in self.said:
            self.bus.publish(key, payload)

    def say_again(self) -> None:
        """What the last decision said, again, in the order said: its diagnostics and mind, then the last two
        valences, then the move."""
        valence = topics.valence(self.run_id, self.name)
        for key, payload in self.said:
            if key == valence:
                for t in sorted(self.valences_said):
                    self.bus.publish(key, self.valences_said[t])
            else:
                self.bus.publish(key, payload)

    async def run(self) -> int:
        self.declare()
        while True:
            obs = await self.queue.get()
            while not self.queue.empty():  # back from a stop: only the newest observation is current
                obs = max(obs, self.queue.get_nowait(), key=lambda o: (o.done, o.tick))
            if self.unsaid or obs.tick == self.mind.tick:
                # resumed (it cannot know how much of its last tick went out before it died: all of it may
                # have, and the world moved on, even to its end), or the tick is repeated for someone who missed it
                self.say_again()
                self.unsaid = False
            if obs.done:
                break
            if obs.tick <= self.mind.tick:
                continue
            await self._await_valences(obs.peers, obs.tick - 1)
            self.act(obs)
        self.status("done", self.mind.tick)
        return 0
