"""The page of a person in an agent's place: what it shows, served on loopback.

It shows what the agent perceives — its field of consciousness drawn through
its projective chart over a floor and a horizon, a map of what it believes and
when each entity was last seen, what it likes (its own preferences from the
scenario), the valence the others express, what each of its moves did, the
tick and, in lockstep, the time left — and sends the person's commands (moves
from the arrow keys or buttons, the valence from a slider) to the service.
Every open tab shows the same state: the service's.

An agent hears neither the world's acted nor its blocked list, so what a move
did is read from the agent's own successive poses (``move_outcome``).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Callable

import numpy as np

from pcm_lib.beliefs import Beliefs, Sighting
from pcm_lib.geometry import wrap_angle
from pcm_lib.messages import Observation
from pcm_lib.moves import MoveSet, apply_moves, blocked
from pcm_lib.scenario import Setup

from ..ui.chart import chart_facts, chart_triangles
from ..ui.web import WebFront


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
        what = ", ".join(by) if by else "something you cannot see where you believe it"
        return {"move": move, "result": "blocked", "by": by, "text": f"{move}: blocked by {what}; you did not move"}
    return {"move": move, "result": "moved by the scene", "by": [],
            "text": f"{move}: the scene moved you (a scripted event)"}


class PersonPage:
    """The page's own state (the view, the outcomes, the valence heard, the end) and its web front.

    ``choices()``: the service's state the page shows with it (the tick, the clock, the person's choices);
    ``command`` and ``on_connect``: what the page's commands and a newly opened socket call.
    """

    def __init__(self, setup: Setup, index: int, moves: MoveSet, beliefs: Beliefs, others: list[str],
                 choices: Callable[[], dict], command: Callable[[dict], None], on_connect: Callable[[], None]):
        self.setup, self.index, self.moves, self.beliefs = setup, index, moves, beliefs
        self.names = list(setup.scene.names)
        self.choices = choices
        self.heard: dict[str, float] = {a: 0.0 for a in others}
        self.view: list[dict] = []
        self.outcomes: list[dict] = []
        self.finished: dict | None = None
        self.facts = self._scene_facts()
        self.web = WebFront("human.html", command, self.snapshot, on_connect=on_connect)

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

    def snapshot(self) -> dict:
        b = self.beliefs
        return {
            **self.facts, **self.choices(),
            "outcomes": self.outcomes[-8:], "heard": self.heard, "view": self.view, "finished": self.finished,
            "map": {n: {"pose": [float(x) for x in b.own.poses[i]], "last_seen": int(b.own.last_seen[i])}
                    for i, n in enumerate(self.names)},
        }

    async def broadcast(self) -> None:
        await self.web.broadcast(self.snapshot())

    def push(self) -> None:
        """Broadcast from a callback, when the loop runs."""
        try:
            asyncio.get_running_loop().create_task(self.broadcast())
        except RuntimeError:
            pass

    def see(self, own_pose: np.ndarray, sightings: list[Sighting]) -> None:
        """The bodies seen, through the agent's chart: triangles in (right', up', z')."""
        entries = []
        for s in sightings:
            e = s.entity if s.entity is not None else next(i for i, k in enumerate(self.setup.kinds) if k == s.kind)
            entries.append((self.names[s.entity] if s.entity is not None else f"{s.kind}?", e, s.pose))
        self.view = chart_triangles(self.setup.scene, own_pose, entries)

    def moved(self, prev: Observation, obs: Observation, move: str | None) -> None:
        """What ``move``, sent for tick ``prev.tick`` (None: none sent), did, seen at ``obs``."""
        sc = self.setup.scene
        if prev.hold:
            self.outcomes.append({"tick": prev.tick, "move": "stay", "result": "held", "by": [],
                                  "text": "held in place by the scene (the first ticks hold everyone)"})
            return
        others = [i for i in range(sc.n_entities) if i != self.index]
        out = move_outcome(move, np.array(prev.own_pose), np.array(obs.own_pose), self.moves,
                           float(sc.radii[self.index]), self.beliefs.own.poses[others, :2], sc.radii[others],
                           [self.names[i] for i in others])
        self.outcomes.append({"tick": prev.tick, **out})

    def finish(self, obs: Observation, run_id: str, out: Path | None) -> None:
        """The end of the run: the outcomes counted, and the run's outputs when they are on disk."""
        counts: dict[str, int] = {}
        for o in self.outcomes:
            counts[o["result"]] = counts.get(o["result"], 0) + 1
        outputs = None
        if out is not None and (out / "run.mcap").exists():
            outputs = {"dir": str(out), "recording": str(out / "run.mcap"), "summary": str(out / "summary.json"),
                       "trajectory": str(out / "trajectory.json"), "replay": f"pcm view --replay {out}"}
        self.finished = {"ticks": obs.tick, "run_id": run_id, "outcomes": counts, "outputs": outputs}
