"""A person in place of an agent: the same topics, the same schemas, no mind.

It subscribes to exactly what an agent subscribes to (its observation, the
others' valence) and publishes exactly what the world and the others hear from
an agent (a valence, then a move from the same move set); nobody else can tell
the difference.  A local web page shows the person what the agent perceives —
its field of consciousness drawn through its projective chart, a map of what it
believes and when each entity was last seen, the valence the others express,
the tick and, in lockstep, the time left — and takes moves from the arrow keys
or buttons and the valence from a slider.  In lockstep the world waits for the
person up to its deadline; in real time the last command holds until changed.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np

from pcm_lib.beliefs import Beliefs, Sighting
from pcm_lib.geometry import body_vertices_world, projective_chart, world_to_local
from pcm_lib.messages import Observation
from pcm_lib.moves import MoveSet
from pcm_lib.scenario import Setup

from ..bus import Bus
from ..web import WebFront
from .port import AgentPort


class HumanService(AgentPort):
    def __init__(self, bus: Bus, run_id: str, setup: Setup, agent: str, initial: np.ndarray,
                 clock: str = "lockstep", deadline_s: float = 10.0, script: list[tuple[str, float]] | None = None):
        super().__init__(bus, run_id, setup, agent)
        sc = setup.scene
        self.moves = MoveSet.from_params(sc.params)
        self.beliefs = Beliefs.initial(self.index, sc.n_agents, setup.kinds, initial)
        self.clock, self.deadline_s = clock, deadline_s
        self.script = list(script) if script is not None else None
        self.valence = 0.0
        self.held_move = "stay"
        self.heard: dict[str, float] = {a: 0.0 for a in self.others}
        self.tick = -1
        self.awaiting: Observation | None = None
        self.deadline_at = 0.0
        self.acted_tick = -1
        self.said: tuple[int, str, float] | None = None  # the last action, said again on a repeated observation
        self.last_view: list[dict] = []
        self.web = WebFront("human.html", self.command, self.snapshot)
        self.done = asyncio.Event()

    def hear(self, agent: str, tick: int, valence: float) -> None:
        self.heard[agent] = valence

    def publish_action(self, tick: int, move: str, valence: float) -> None:
        super().publish_action(tick, move, valence)
        self.acted_tick = tick
        self.said = (tick, move, valence)

    # --- the person -----------------------------------------------------------------
    def command(self, cmd: dict) -> None:
        """{"valence": v} sets the expressed valence; {"move": name} acts (or holds, in real time)."""
        if "valence" in cmd:
            v = float(cmd["valence"])
            if not math.isfinite(v) or not -1.0 <= v <= 1.0:
                raise ValueError("valence must lie in [-1, 1]")
            self.valence = v
        if "move" in cmd:
            move = str(cmd["move"])
            if move not in self.moves.names:
                raise ValueError(f"unknown move {move!r}; moves are {list(self.moves.names)}")
            self.held_move = move
            obs = self.awaiting
            if obs is not None and self.clock == "lockstep" and self.acted_tick < obs.tick:
                self.publish_action(obs.tick, move, self.valence)
                self.awaiting = None
        asyncio.get_running_loop().create_task(self.web.broadcast(self.snapshot()))

    def field_view(self, own_pose: np.ndarray, sightings: list[Sighting]) -> list[dict]:
        """The bodies seen, through the agent's chart: triangles in (right', up', z')."""
        sc = self.setup.scene
        p = sc.params
        out = []
        for s in sightings:
            e = s.entity if s.entity is not None else next(i for i, k in enumerate(self.setup.kinds) if k == s.kind)
            body = sc.bodies[e]
            local = world_to_local(body_vertices_world(body.vertices, s.pose), own_pose, p)
            tris = local[body.faces]
            keep = (tris[..., 2] > 1e-3).all(axis=1)
            chart = projective_chart(tris[keep], p.c)
            name = self.names[s.entity] if s.entity is not None else f"{s.kind}?"
            out.append({"name": name, "tris": np.round(chart[..., [1, 0, 2]], 5).tolist()})
        return out

    def snapshot(self) -> dict:
        b = self.beliefs
        p = self.setup.scene.params
        left = max(0.0, self.deadline_at - time.monotonic()) if self.awaiting is not None else 0.0
        return {
            "agent": self.name, "tick": self.tick, "clock": self.clock, "awaiting": self.awaiting is not None,
            "seconds_left": round(left, 2), "valence": self.valence, "held_move": self.held_move,
            "moves": list(self.moves.names), "heard": self.heard, "view": self.last_view,
            "fov_h_deg": p.fov_h_deg, "chart_extent": [math.tan(p.half_fov_h) / p.c, math.tan(p.half_fov_v) / p.c],
            "map": {n: {"pose": [float(x) for x in b.own.poses[i]], "last_seen": int(b.own.last_seen[i])}
                    for i, n in enumerate(self.names)},
        }

    async def run(self, http_port: int = 0) -> None:
        self.declare()
        if self.script is None:
            url = await self.web.start("127.0.0.1", http_port)
            print(f"# {self.name}: open {url}", flush=True)
        try:
            while True:
                obs = await self.queue.get()
                if obs.done:
                    break
                if obs.tick <= self.acted_tick:  # the tick repeated for someone who rejoined
                    if self.said is not None and self.said[0] == obs.tick:
                        super().publish_action(*self.said)
                    continue
                self.tick = obs.tick
                sights = self.sightings_of(obs)
                self.beliefs.update(np.array(obs.own_pose, dtype=float), sights, obs.tick, self.setup.scene.params)
                self.last_view = self.field_view(np.array(obs.own_pose, dtype=float), sights)
                if self.script is not None:  # one entry per tick, as an agent decides every tick
                    move, self.valence = self.script.pop(0) if self.script else ("stay", self.valence)
                    self.publish_action(obs.tick, "stay" if obs.hold else move, self.valence)
                elif obs.hold:
                    self.publish_action(obs.tick, "stay", self.valence)
                elif self.clock == "realtime":
                    self.publish_action(obs.tick, self.held_move, self.valence)
                else:
                    self.awaiting = obs
                    self.deadline_at = time.monotonic() + self.deadline_s
                await self.web.broadcast(self.snapshot())
        finally:
            await self.web.stop()
        self.status("done", self.tick)
