"""A person in place of an agent: the same topics, the same schemas, no mind.

It subscribes to exactly what an agent subscribes to (its observation, the
others' valence) and publishes exactly what the world and the others hear from
an agent (a valence, then a move from the same move set); nobody else can tell
the difference.  The person sees and acts through a local web page
(``person_page.PersonPage``), or a script acts in their place.

The service's state is the one truth: every open tab shows it and every
command changes it.  In lockstep a move chosen while the world is not asking
waits, queued (one at most: a newer choice replaces it), for the next tick
that asks.  The world waits for the person up to its deadline; before the
first person has opened the page the service says so (status 'waiting'), and
the world's deadline starts once the page is open.  In real time the last
command holds until changed.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from pcm_lib.beliefs import Beliefs
from pcm_lib.messages import Observation
from pcm_lib.moves import MoveSet
from pcm_lib.scenario import Setup

from ..runtime.bus import Bus
from .person_page import PersonPage, http_port_error
from .port import AgentPort


class HumanService(AgentPort):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, agent: str, initial: np.ndarray,
                 clock: str = "lockstep", deadline_s: float = 10.0, script: list[tuple[str, float]] | None = None,
                 out: Path | None = None, http_port: int = 0):
        """``script``: (move, valence) per tick instead of a person (no page); ``http_port``: the page's
        port on 127.0.0.1 (0: any free port); ``out``: the run's directory, offered on the page at the end."""
        super().__init__(bus, run_id, setup, agent)
        self.http_port = http_port
        sc = setup.scene
        self.moves = MoveSet.from_params(sc.params)
        self.beliefs = Beliefs.initial(self.index, sc.n_agents, setup.kinds, initial)
        self.clock, self.deadline_s = clock, deadline_s
        self.script = list(script) if script is not None else None
        self.out = out
        self.valence = 0.0
        self.held_move = "stay"  # real time: the move that holds
        self.queued: str | None = None  # lockstep: the move waiting for the next tick that asks
        self.tick = -1
        self.awaiting: Observation | None = None
        self.deadline_at: float | None = 0.0
        self.acted_tick = -1
        self.said: tuple[int, str, float] | None = None  # the last action, said again on a repeated observation
        self.sent: dict[int, str] = {}  # tick -> the move published for it
        self.last_obs: Observation | None = None
        self.person_seen = False
        self.page = PersonPage(setup, self.index, self.moves, self.beliefs, self.others, self.choices,
                               self.command, self.person_connected)

    # --- the bus ----------------------------------------------------------------------
    def hear(self, agent: str, tick: int, valence: float) -> None:
        self.page.heard[agent] = valence
        self.page.push()

    def publish_action(self, tick: int, move: str, valence: float) -> None:
        super().publish_action(tick, move, valence)
        self.acted_tick = tick
        self.said = (tick, move, valence)
        self.sent[tick] = move

    # --- the person -----------------------------------------------------------------
    def person_connected(self) -> None:
        """A page opened its socket: the first one starts the deadline the world was holding."""
        if self.person_seen or self.script is not None:
            return
        self.person_seen = True
        if self.awaiting is not None:
            self.deadline_at = time.monotonic() + self.deadline_s
        self.status("ready", self.tick, "a person has opened the page")

    def command(self, cmd: dict) -> None:
        """{"valence": v} sets the expressed valence, {"valence_delta": d} changes it;
        {"move": name} acts now if the world asks, else queues it (in real time: holds it)."""
        if "valence" in cmd or "valence_delta" in cmd:
            key = "valence" if "valence" in cmd else "valence_delta"
            v = float(cmd[key])
            if not math.isfinite(v):
                raise ValueError(f"{key} must be a finite number")
            if key == "valence_delta":
                v = round(max(-1.0, min(1.0, self.valence + v)), 6)
            if not -1.0 <= v <= 1.0:
                raise ValueError("valence must lie in [-1, 1]")
            self.valence = v
        if "move" in cmd:
            move = str(cmd["move"])
            if move not in self.moves.names:
                raise ValueError(f"unknown move {move!r}; moves are {list(self.moves.names)}")
            if self.clock == "realtime":
                self.held_move = move
            else:
                obs = self.awaiting
                if obs is not None and self.acted_tick < obs.tick:
                    self.publish_action(obs.tick, move, self.valence)
                    self.awaiting = None
                else:
                    self.queued = move
        self.page.push()

    def choices(self) -> dict:
        """What the page shows of the service: the tick, the clock and time left, the person's choices."""
        waiting_person = self.awaiting is not None and not self.person_seen
        left = (max(0.0, self.deadline_at - time.monotonic())
                if self.awaiting is not None and self.deadline_at is not None and not waiting_person else None)
        return {
            "agent": self.name, "tick": self.tick, "clock": self.clock, "awaiting": self.awaiting is not None,
            "deadline_s": self.deadline_s, "seconds_left": None if left is None else round(left, 2),
            "valence": self.valence, "held_move": self.held_move, "queued": self.queued,
            "sent": ({"tick": self.acted_tick, "move": self.sent[self.acted_tick]}
                     if self.acted_tick == self.tick and self.acted_tick in self.sent else None),
        }

    # --- the ticks --------------------------------------------------------------------
    def _decide(self, obs: Observation) -> None:
        """The move of tick ``obs.tick``, if it is chosen already (script, hold, real time, queue); else wait for
        the person."""
        if self.script is not None:  # one entry per tick, as an agent decides every tick
            move, self.valence = self.script.pop(0) if self.script else ("stay", self.valence)
            self.publish_action(obs.tick, "stay" if obs.hold else move, self.valence)
        elif obs.hold:
            self.publish_action(obs.tick, "stay", self.valence)
        elif self.clock == "realtime":
            self.publish_action(obs.tick, self.held_move, self.valence)
        elif self.queued is not None:  # chosen before the world asked: this tick takes it
            move, self.queued = self.queued, None
            self.publish_action(obs.tick, move, self.valence)
        else:
            self.awaiting = obs
            if self.person_seen:
                self.deadline_at = time.monotonic() + self.deadline_s
            else:  # the world holds its deadline until the page is open
                self.deadline_at = None
                self.status("waiting", obs.tick, "waiting for a person to open the page")

    def _observe(self, obs: Observation) -> None:
        """A new tick: what the last move did, the beliefs and the view updated, then the decision."""
        if self.last_obs is not None and obs.tick == self.last_obs.tick + 1:
            self.page.moved(self.last_obs, obs, self.sent.get(self.last_obs.tick))
        self.tick = obs.tick
        self.awaiting = None
        sights = self.sightings_of(obs)
        self.beliefs.update(np.array(obs.own_pose, dtype=float), sights, obs.tick, self.setup.scene.params)
        self.page.see(np.array(obs.own_pose, dtype=float), sights)
        self.last_obs = obs
        self._decide(obs)

    async def run(self) -> int:
        web = self.page.web
        if self.script is None:  # the page's port first: nobody is told we are alive before it is ours
            try:
                url = await web.start("127.0.0.1", self.http_port)
            except OSError as exc:
                raise http_port_error(self.http_port, exc) from None
        self.declare()
        if self.script is None:
            print(f"# {self.name}: open {url}", flush=True)
        try:
            while True:
                obs = await self.queue.get()
                if obs.done:
                    if self.last_obs is not None and not self.last_obs.done:
                        self.page.moved(self.last_obs, obs, self.sent.get(self.last_obs.tick))
                    self.awaiting = None
                    self.page.finish(obs, self.run_id, self.out)
                    await self.page.broadcast()
                    break
                if self.last_obs is not None and obs.tick <= self.last_obs.tick:  # repeated for one who rejoined
                    if self.said is not None and self.said[0] == obs.tick:
                        super().publish_action(*self.said)
                    continue
                self._observe(obs)
                await self.page.broadcast()
        finally:
            await web.stop("run finished" if self.page.finished else "")
        self.status("done", self.tick)
        return 0
