"""A person in place of an agent: the same topics, the same schemas, no mind.

It subscribes to exactly what an agent subscribes to (its observation, the
others' valence) and publishes exactly what the world and the others hear from
an agent (a valence, then a move from the same move set); nobody else can tell
the difference.  A local web page shows the person what the agent perceives —
its field of consciousness drawn through its projective chart over a floor and
a horizon, a map of what it believes and when each entity was last seen, what
it likes (its own preferences from the scenario), the valence the others
express, what each of its moves did, the tick and, in lockstep, the time left —
and takes moves from the arrow keys or buttons and the valence from a slider.

The service's state is the one truth: every open tab shows it and every
command changes it.  In lockstep a move chosen while the world is not asking
waits, queued (one at most: a newer choice replaces it), for the next tick
that asks.  The world waits for the person up to its deadline; before the
first person has opened the page the service says so (status 'waiting'), and
the world's deadline starts once the page is open.  In real time the last
command holds until changed.

An agent hears neither the world's acted nor its blocked list, so what a move
did is read from the agent's own successive poses (``move_outcome``).
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import numpy as np

from pcm_lib.beliefs import Beliefs, Sighting
from pcm_lib.geometry import wrap_angle
from pcm_lib.messages import Observation
from pcm_lib.moves import MoveSet, apply_moves, blocked
from pcm_lib.scenario import Setup

from ..runtime.bus import Bus
from ..ui.chart import chart_facts, chart_triangles
from ..ui.web import WebFront
from .port import AgentPort


class HttpPortError(OSError):
    """The page's port cannot be listened on (the one line a person reads)."""


def http_port_error(port: int, exc: OSError) -> HttpPortError:
    why = "is already in use" if exc.errno == 98 else f"cannot be listened on ({exc.strerror or exc})"
    return HttpPortError(f"--http-port {port}: 127.0.0.1:{port} {why}")


def move_outcome(move: str | None, before: np.ndarray, after: np.ndarray, moves: MoveSet, radius: float,
                 others_xy: np.ndarray, others_radii: np.ndarray, others: list[str], tol: float = 1e-6) -> dict:
    """What a move did, read from the pose before and after it.

    ``move`` None: no move of this agent reached the world in time.  Blocked:
    the turn happened but not the translation; the bodies named are those
    (at the poses the agent believes) the unobstructed step would have entered.
    A pose that is neither the move's result nor its blocked result was set
    by the scene (a scripted event).
    """
    before, after = np.asarray(before, float), np.asarray(after, float)
    d_xy = float(np.hypot(*(after[:2] - before[:2])))
    d_th = float(wrap_angle(after[2] - before[2]))
    if move is None:
        if d_xy < tol and abs(d_th) < tol:
            return {"move": None, "result": "timed out", "by": [], "text": "timed out: no move in time, you stayed"}
        return {"move": None, "result": "moved by the scene", "by": [],
                "text": "timed out, and the scene moved you"}
    m = moves.index(move)
    free = apply_moves(before, moves.forward_m[m:m + 1], moves.turn_rad[m:m + 1])[0]
    turned_only = np.array([before[0], before[1], free[2]])
    same = lambda a, b: float(np.hypot(*(a[:2] - b[:2]))) < tol and abs(float(wrap_angle(a[2] - b[2]))) < tol
    fwd = float(moves.forward_m[m])
    if same(after, free):
        if fwd != 0.0:
            return {"move": move, "result": "moved", "by": [], "text": f"{move}: moved {abs(fwd) * 100:.0f} cm"}
        if moves.turn_rad[m] != 0.0:
            deg = math.degrees(float(moves.turn_rad[m]))
            return {"move": move, "result": "turned", "by": [],
                    "text": f"{move}: turned {abs(deg):.0f}° {'left' if deg > 0 else 'right'}"}
        return {"move": move, "result": "stayed", "by": [], "text": "stay: you stayed"}
    if fwd != 0.0 and same(after, turned_only):
        hit = blocked(before[None, :2], free[None, :2], radius, np.asarray(others_xy, float)[:, None, :],
                      np.asarray(others_radii, float)[:, None])
        by = [n for n, h in zip(others, np.atleast_1d(hit)) if h] if len(others) else []
        by = by or []
        what = ", ".join(by) if by else "something you cannot see where you believe it"
        return {"move": move, "result": "blocked", "by": by, "text": f"{move}: blocked by {what}; you did not move"}
    return {"move": move, "result": "moved by the scene", "by": [],
            "text": f"{move}: the scene moved you (a scripted event)"}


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
        self.heard: dict[str, float] = {a: 0.0 for a in self.others}
        self.tick = -1
        self.awaiting: Observation | None = None
        self.deadline_at: float | None = 0.0
        self.acted_tick = -1
        self.said: tuple[int, str, float] | None = None  # the last action, said again on a repeated observation
        self.sent: dict[int, str] = {}  # tick -> the move published for it
        self.last_obs: Observation | None = None
        self.outcomes: list[dict] = []
        self.person_seen = False
        self.finished: dict | None = None
        self.last_view: list[dict] = []
        self.web = WebFront("human.html", self.command, self.snapshot, on_connect=self.person_connected)
        self._static = self._scene_facts()

    def _scene_facts(self) -> dict:
        """What does not change during a run: preferences, chart bounds, the floor's distance lines."""
        sc, p = self.setup.scene, self.setup.scene.params
        q = self.setup.specs[self.index].prefs[self.index]
        prefs = {n: float(q[i]) for i, n in enumerate(self.names) if i != self.index}
        return {
            "scenario": self.setup.scenario, "condition": self.setup.condition, "q_n": p.q_n, "prefs": prefs,
            "kinds": {n: ("you" if i == self.index else "agent" if i < sc.n_agents else "object")
                      for i, n in enumerate(self.names)},
            "moves": list(self.moves.names), "fov_h_deg": p.fov_h_deg, **chart_facts(p),
            "step_m": p.step_m, "turn_deg": p.turn_deg,
        }

    def hear(self, agent: str, tick: int, valence: float) -> None:
        self.heard[agent] = valence
        self._push()

    def publish_action(self, tick: int, move: str, valence: float) -> None:
        super().publish_action(tick, move, valence)
        self.acted_tick = tick
        self.said = (tick, move, valence)
        self.sent[tick] = move

    def _push(self) -> None:
        try:
            asyncio.get_running_loop().create_task(self.web.broadcast(self.snapshot()))
        except RuntimeError:
            pass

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
        self._push()

    def field_view(self, own_pose: np.ndarray, sightings: list[Sighting]) -> list[dict]:
        """The bodies seen, through the agent's chart: triangles in (right', up', z')."""
        entries = []
        for s in sightings:
            e = s.entity if s.entity is not None else next(i for i, k in enumerate(self.setup.kinds) if k == s.kind)
            entries.append((self.names[s.entity] if s.entity is not None else f"{s.kind}?", e, s.pose))
        return chart_triangles(self.setup.scene, own_pose, entries)

    def _outcome_of(self, prev: Observation, obs: Observation) -> dict:
        """What the move of tick ``prev.tick`` did, seen at ``obs``."""
        sc = self.setup.scene
        if prev.hold:
            return {"tick": prev.tick, "move": "stay", "result": "held", "by": [],
                    "text": "held in place by the scene (the first ticks hold everyone)"}
        move = self.sent.get(prev.tick)
        others = [i for i in range(sc.n_entities) if i != self.index]
        out = move_outcome(move, np.array(prev.own_pose), np.array(obs.own_pose), self.moves,
                           float(sc.radii[self.index]), self.beliefs.own.poses[others, :2], sc.radii[others],
                           [self.names[i] for i in others])
        return {"tick": prev.tick, **out}

    def snapshot(self) -> dict:
        b = self.beliefs
        waiting_person = self.awaiting is not None and not self.person_seen
        left = (max(0.0, self.deadline_at - time.monotonic())
                if self.awaiting is not None and self.deadline_at is not None and not waiting_person else None)
        return {
            **self._static,
            "agent": self.name, "tick": self.tick, "clock": self.clock, "awaiting": self.awaiting is not None,
            "deadline_s": self.deadline_s, "seconds_left": None if left is None else round(left, 2),
            "valence": self.valence, "held_move": self.held_move, "queued": self.queued,
            "sent": ({"tick": self.acted_tick, "move": self.sent[self.acted_tick]}
                     if self.acted_tick == self.tick and self.acted_tick in self.sent else None),
            "outcomes": self.outcomes[-8:], "heard": self.heard, "view": self.last_view,
            "finished": self.finished,
            "map": {n: {"pose": [float(x) for x in b.own.poses[i]], "last_seen": int(b.own.last_seen[i])}
                    for i, n in enumerate(self.names)},
        }

    def _finish(self, obs: Observation) -> None:
        counts: dict[str, int] = {}
        for o in self.outcomes:
            counts[o["result"]] = counts.get(o["result"], 0) + 1
        out = None
        if self.out is not None and (self.out / "run.mcap").exists():
            out = {"dir": str(self.out), "recording": str(self.out / "run.mcap"),
                   "summary": str(self.out / "summary.json"), "trajectory": str(self.out / "trajectory.json"),
                   "replay": f"pcm view --replay {self.out}"}
        self.finished = {"ticks": obs.tick, "run_id": self.run_id, "outcomes": counts, "outputs": out}

    async def run(self) -> int:
        if self.script is None:  # the page's port first: nobody is told we are alive before it is ours
            try:
                url = await self.web.start("127.0.0.1", self.http_port)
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
                        self.outcomes.append(self._outcome_of(self.last_obs, obs))
                    self.awaiting = None
                    self._finish(obs)
                    await self.web.broadcast(self.snapshot())
                    break
                if self.last_obs is not None and obs.tick <= self.last_obs.tick:  # repeated for one who rejoined
                    if self.said is not None and self.said[0] == obs.tick:
                        super().publish_action(*self.said)
                    continue
                if self.last_obs is not None and obs.tick == self.last_obs.tick + 1:
                    self.outcomes.append(self._outcome_of(self.last_obs, obs))
                self.tick = obs.tick
                self.awaiting = None
                sights = self.sightings_of(obs)
                self.beliefs.update(np.array(obs.own_pose, dtype=float), sights, obs.tick, self.setup.scene.params)
                self.last_view = self.field_view(np.array(obs.own_pose, dtype=float), sights)
                self.last_obs = obs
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
                await self.web.broadcast(self.snapshot())
        finally:
            await self.web.stop("run finished" if self.finished else "")
        self.status("done", self.tick)
        return 0
