"""``pcm view``: a spectator's page of a run, live from the bus or replayed from run.mcap.

It reads what the recorder reads of the agents and the world (world states,
moves, valences, diagnostics, minds) and draws the arena from above: every body
at its true pose, objects coloured by the preferences of a chosen agent, each
agent's field of view, its expressed valence as a colour, its trail (broken
where the scene teleports a body), and plots of FE and valence per agent with
tick axes, the scripted events and a cursor at the shown tick.  For the chosen
agent it also draws its mind: its imagined path as ghost poses, the others'
paths as it predicts them, where it believes each body is (and, for each other
agent, where it believes that agent believes the objects are), the FE margin of
its choice, and its field of consciousness through its projective chart.

A tick is drawn once it is whole: every agent's valence and move (and a mind's
diagnostics) of that tick are in, or the world has moved on without them, and
the page says which is missing.  Live, it follows one run at a time; a replay
plays, pauses and steps like a player.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import numpy as np
from aiohttp import web

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, MindMsg, WorldState
from pcm_lib.scenario import Setup
from pcm_lib.trajectory import Tick, Trajectory
from pcm_lib.visibility import visible

from ..runtime.bus import Bus
from ..runtime.recorder import read_messages
from .chart import chart_facts, chart_triangles
from .web import WebFront

log = logging.getLogger("pcm.view")


class Timeline:
    """The run's ``Trajectory`` (poses, events, each agent's valence, move and FE, who acted) with the
    view's extras per tick: each mind's own preferences (from its diagnostics) and its mind's summary.

    ``agents`` come from the scenario when it is known, else from what is heard; ``minds`` (the
    agents that send diagnostics, i.e. not played by a person) from whoever knows who plays
    each agent (the launcher), else they are the agents whose diagnostics have been heard.
    Rejected messages are counted by the trajectory (``rejected``) and logged once per why.
    """

    def __init__(self, agents: list[str] | None = None, minds: list[str] | None = None) -> None:
        self.traj = Trajectory(agents=agents or ())
        self.agents = list(agents) if agents else None
        self.minds = set(minds) if minds is not None else None
        self.speakers: set[str] = set()
        self.diagnosed: set[str] = set()
        self.prefs: dict[int, dict[str, dict[str, float]]] = {}  # tick -> agent -> its preference per other body
        self.mind: dict[int, dict[str, dict]] = {}  # tick -> agent -> mind_summary

    @property
    def rejected(self) -> dict[str, int]:
        """Why -> how many messages were dropped for it."""
        return self.traj.rejected

    @property
    def run_id(self) -> str | None:
        return self.traj.run_id

    @property
    def done(self) -> bool:
        return self.traj.done

    @done.setter
    def done(self, value: bool) -> None:
        self.traj.done = value

    def feed(self, key: str, payload: bytes) -> bool:
        """Take one message; False if it is not for the timeline or is rejected (counted in ``rejected``)."""
        kinds = len(self.traj.rejected)
        kind = key.rsplit("/", 1)[-1]
        if kind == "mind":
            m = self.traj.decode(key, payload, {"mind": MindMsg})
            if m is not None:
                self.mind.setdefault(m.tick, {})[m.agent] = mind_summary(m)
        else:
            m = self.traj.decode(key, payload)
            if m is not None:
                self.traj.add_message(m)
                if isinstance(m, Diagnostics):
                    self.diagnosed.add(m.agent)
                    names = list(m.believed)
                    if m.agent in names and names.index(m.agent) < len(m.prefs):
                        own = m.prefs[names.index(m.agent)]
                        self.prefs.setdefault(m.tick, {})[m.agent] = {n: q for n, q in zip(names, own) if n != m.agent}
        if len(self.traj.rejected) > kinds:  # a new why: said once
            log.warning("view: dropped a message: %s (counted; said once per kind)", next(reversed(self.traj.rejected)))
        if m is not None and not isinstance(m, WorldState):
            self.speakers.add(m.agent)
        return m is not None

    def poses_at(self, t: int) -> dict | None:
        """Every entity's pose at the start of tick ``t``, None if its state has not been heard."""
        tk = self.traj.ticks.get(t)
        return None if tk is None else tk.poses

    def mind_at(self, t: int, agent: str) -> dict | None:
        """``agent``'s mind summary of tick ``t``, if heard."""
        return self.mind.get(t, {}).get(agent)

    def agents_of(self, poses: dict) -> list[str]:
        if self.agents:
            return self.agents
        return [n for n in poses if n in self.speakers or n.startswith("agent")]

    def _missing(self, tk: Tick, nxt: bool) -> dict[str, list[str]]:
        """What has not arrived of tick ``tk``, per agent (``nxt``: the next tick's state is in, so
        what is missing never came)."""
        minds = self.minds if self.minds is not None else self.diagnosed
        out = {}
        for a in self.agents_of(tk.poses):
            heard = tk.agents[a].heard if a in tk.agents else set()
            gone = [what for what, have in (("valence", "valence" in heard),
                                            ("move", bool(heard & {"move", "diagnostics"})),
                                            ("diagnostics", a not in minds or "diagnostics" in heard)) if not have]
            if nxt and a not in tk.acted:
                gone = [g if g != "move" else "move (none in time)" for g in gone]
            if gone:
                out[a] = gone
        return out

    def frames(self) -> list[dict]:
        ticks = self.traj.ticks
        out = []
        for tk in self.traj.played():
            t = tk.tick
            nxt = t + 1 in ticks and ticks[t + 1].poses is not None
            missing = self._missing(tk, nxt)
            over = nxt or self.done
            heard = {a: at.heard for a, at in tk.agents.items()}
            # minds are fetched one at a time (GET /mind): a crowd's would make every push megabytes
            out.append({"tick": t, "poses": {n: list(p) for n, p in tk.poses.items()}, "events": list(tk.events),
                        "valence": {a: at.valence for a, at in tk.agents.items() if "valence" in heard[a]},
                        "fe": {a: at.fe for a, at in tk.agents.items() if "diagnostics" in heard[a]},
                        "move": {a: at.move for a, at in tk.agents.items() if heard[a] & {"move", "diagnostics"}},
                        "prefs": dict(self.prefs.get(t, {})),
                        "acted": list(ticks[t - 1].acted) if t > 0 and t - 1 in ticks else [],
                        "minds": sorted(self.mind.get(t, {})),
                        "missing": missing, "over": over, "whole": not missing or over})
        return out


def mind_summary(m: MindMsg) -> dict:
    """What the page draws of a mind: its path's poses and moves, the others' predicted moves,
    the first moves' FE and the margin, and the worlds it believes and attributes."""
    return {"planned": m.planned, "dp": m.dp, "chosen": m.chosen, "fe": m.fe, "margin": m.margin,
            "moves": list(m.moves), "first_move_fe": list(m.first_move_fe),
            "own": {n: list(p) for n, p in m.own.items()},
            "attributed": {a: {n: list(p) for n, p in w.items()} for a, w in m.attributed.items()},
            "path": [{"move": s.move, "predicted": dict(s.predicted), "fe": s.fe,
                      "poses": {n: list(p) for n, p in s.poses.items()}} for s in m.path]}


def scene_info(setup: Setup | None, humans: tuple[str, ...] = ()) -> dict:
    """What the page needs of the scenario: footprints (length, width) of every body, the field of
    view, the agents and their own preferences as the scenario starts them, the scripted events
    (tick, action, entities), and the projective chart's bounds and floor lines; ``humans``: the agents
    people play in this run (its deployment)."""
    if setup is None:
        return {"bodies": {}, "fov_h_deg": 90.0, "agents": [], "prefs": {}, "q_n": 0.5, "events": [],
                "iterations": None, "humans": [], "kinds": {}}
    sc = setup.scene
    bodies = {}
    for name, body in zip(sc.names, sc.bodies):
        lo, hi = body.vertices.min(axis=0), body.vertices.max(axis=0)
        bodies[name] = [float(hi[0] - lo[0]), float(hi[1] - lo[1])]
    agents = list(sc.names[: sc.n_agents])
    prefs = {a: {n: float(q) for n, q in zip(sc.names, setup.specs[i].prefs[i]) if n != a}
             for i, a in enumerate(agents)}
    events = [{"at": ev.at, "action": ev.action, "entities": [sc.names[i] for i in ev.entities]}
              for ev in setup.events if not (ev.action == "hold" and ev.at == 0)]  # the first ticks' hold is no news
    return {"bodies": bodies, "fov_h_deg": sc.params.fov_h_deg, "agents": agents,
            "view_range_m": min(1.0, sc.params.far_units * sc.params.unit_m), "prefs": prefs,
            "q_n": sc.params.q_n, "events": events, "iterations": setup.iterations, "humans": list(humans),
            "kinds": {n: ("agent" if i < sc.n_agents else "object") for i, n in enumerate(sc.names)},
            **chart_facts(sc.params)}


def field_of(setup: Setup, poses: dict, agent: str) -> list[dict]:
    """The bodies ``agent`` sees at the true ``poses``, through its projective chart (as perception
    gives them to it: a look-alike by its kind only)."""
    sc = setup.scene
    i = list(sc.names).index(agent)
    arr = np.array([poses[n] for n in sc.names], dtype=float)
    seen = np.flatnonzero(visible(sc, arr, i))
    entries = [(sc.names[e] if setup.kinds[e] is None else f"{setup.kinds[e]}?", int(e), arr[e]) for e in seen]
    return chart_triangles(sc, arr[i], entries)


class ViewError(Exception):
    """What ``pcm view`` cannot do, in one line naming the option."""


def recording_path(arg: str) -> Path:
    """--replay's argument: a run.mcap, or a run's directory holding one."""
    path = Path(arg)
    if path.is_dir():
        if not (path / "run.mcap").is_file():
            raise ViewError(f"--replay {arg}: a directory without a run.mcap")
        path = path / "run.mcap"
    elif not path.exists():
        raise ViewError(f"--replay {arg}: no such file or directory")
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise ViewError(f"--replay {arg}: not a pcm recording (not MCAP: no MCAP header)")
    return path


def load_recording(path: Path, timeline: Timeline | None = None) -> Timeline:
    """Every tick of a recording; a file that is not a pcm recording is refused."""
    timeline = timeline or Timeline()
    try:
        for key, _, _, data in read_messages(path):
            timeline.feed(key, data)
    except Exception as exc:  # whatever the mcap reader makes of a file that is no mcap
        raise ViewError(f"--replay {path}: not a pcm recording (not MCAP: {exc})") from None
    timeline.done = True  # a recording is the whole of what was heard
    if not timeline.frames():
        raise ViewError(f"--replay {path}: not a pcm recording (no world state in it)")
    return timeline


def live_bus(connect: str, user: str | None, password: str | None, loop: asyncio.AbstractEventLoop) -> Bus:
    """A client session on the run's router; a router that does not answer is one line."""
    from ..runtime.bus import BusError, ZenohBus, zenoh_config

    try:
        return ZenohBus(zenoh_config(connect=connect, user=user, password=password), loop)
    except BusError:
        raise ViewError(f"--connect {connect}: no Zenoh router answers there, or it refused the credentials") from None


def run_of(key: str) -> str:
    """The run id in a key ``pcm/<run>/...``."""
    return key.split("/", 2)[1]


class ViewService:
    """Not a participant: it only listens (live) or reads a file (replay).

    Live, it follows one run: the one named (``run_id``) or, with ``run_id``
    '*', the first whose world state it sees; it says which (``chosen_by``: how
    the named run was chosen), and that it is waiting until that run's first
    state arrives.  Other runs on the same router are ignored.  ``minds``: the
    agents that are not played by a person, when known (see ``Timeline``); ``humans``: the agents
    people play, for the page to say so.
    """

    SUFFIXES = ("world/state", "agent/*/move", "agent/*/valence", "agent/*/diagnostics", "agent/*/mind")

    def __init__(self, bus: Bus | None, run_id: str, setup: Setup | None, replay: Path | None = None,
                 chosen_by: str = "named by --run-id", minds: list[str] | None = None,
                 humans: tuple[str, ...] = ()):
        self.bus = bus
        self.run_id = run_id
        self.setup = setup
        self.following = None if run_id == "*" else run_id
        self.chosen_by = chosen_by
        self.others: set[str] = set()
        agents = list(setup.scene.names[: setup.scene.n_agents]) if setup is not None else None
        self.timeline = Timeline(agents, minds)
        if replay is not None:
            load_recording(replay, self.timeline)
        self.info = scene_info(setup, humans)
        self.replay = replay
        self.web = WebFront("view.html", None, self.snapshot)
        self.web.app.router.add_get("/field", self._field)
        self.web.app.router.add_get("/mind", self._mind)
        self._pending = False
        self.replay_dir: str | None = None  # where the followed run's recording is (the launcher knows it)

    def _label(self) -> str:
        """What the page shows as the run: its id, how it was chosen, or that it is awaited."""
        if self.replay is not None:
            return self.timeline.run_id or self.run_id
        if self.following is None:
            return "waiting for a run to start (the first one seen will be followed)"
        how = self.chosen_by if self.run_id != "*" else "the first run seen"
        if not self.timeline.frames():
            return f"{self.following} ({how}; waiting for it to start)"
        return f"{self.following} ({how})"

    def snapshot(self) -> dict:
        frames = self.timeline.frames()
        return {"info": self.info, "frames": frames, "live": self.replay is None,
                "done": self.timeline.done, "run_id": self._label(), "following": self.following,
                "waiting": self.replay is None and not frames, "other_runs": sorted(self.others),
                "replay_command": (f"pcm view --replay {self.replay_dir}" if self.replay_dir else None)}

    async def _field(self, request: web.Request) -> web.Response:
        """GET /field?agent=A&tick=T: A's field of consciousness at tick T, from the true poses."""
        agent, tick = request.query.get("agent", ""), request.query.get("tick", "")
        if self.setup is None:
            return web.json_response({"error": "the scenario is not known: start pcm view with it "
                                               "(pcm view SCENARIO ...) to see fields of consciousness"}, status=404)
        poses = self.timeline.poses_at(int(tick)) if tick.lstrip("-").isdigit() else None
        if not poses or agent not in self.info["agents"]:
            return web.json_response({"error": f"no tick {tick!r} of agent {agent!r}"}, status=404)
        return web.json_response({"agent": agent, "tick": int(tick), "view": field_of(self.setup, poses, agent)})

    async def _mind(self, request: web.Request) -> web.Response:
        """GET /mind?agent=A&tick=T: what the page draws of A's pcm.Mind of tick T."""
        agent, tick = request.query.get("agent", ""), request.query.get("tick", "")
        mind = self.timeline.mind_at(int(tick), agent) if tick.lstrip("-").isdigit() else None
        if mind is None:
            return web.json_response({"error": f"no mind of agent {agent!r} at tick {tick!r}"}, status=404)
        return web.json_response(mind)

    def _broadcast_soon(self) -> None:
        """One push for a burst of messages (a tick's valences, moves, diagnostics and minds)."""
        if self._pending:
            return
        self._pending = True

        async def push() -> None:
            await asyncio.sleep(0.03)
            self._pending = False
            await self.web.broadcast(self.snapshot())

        asyncio.get_running_loop().create_task(push())

    def _on_any(self, key: str, payload: bytes) -> None:
        run = run_of(key)
        if self.following is None:
            if not key.endswith("/world/state"):
                return  # a run is followed from its world's state on
            self.following = run
            print(f"# view: following run {run} (the first seen)", flush=True)
        if run != self.following:
            self.others.add(run)
            return
        if self.timeline.feed(key, payload):
            self._broadcast_soon()

    async def start(self, http_port: int = 0) -> str:
        """Listen (live) and serve the page; its URL."""
        if self.replay is None:
            root = topics.root(self.run_id) if self.run_id != "*" else "pcm/*"
            for suffix in self.SUFFIXES:
                self.bus.subscribe(f"{root}/{suffix}", self._on_any)
        return await self.web.start("127.0.0.1", http_port)

    async def stop(self) -> None:
        await self.web.broadcast(self.snapshot())
        await self.web.stop("run finished" if self.timeline.done else "")

    async def run(self, http_port: int = 0, until_done: bool = False) -> None:
        url = await self.start(http_port)
        print(f"# view: open {url}", flush=True)
        try:
            while not (until_done and self.timeline.done):
                await asyncio.sleep(0.2)
        finally:
            await self.stop()


def replay_setup(recording: Path):
    """The scenario of a recording, from the summary.json the launcher leaves beside it (None: none)."""
    from ..runtime.node import RunSpec, resolve
    from ..runtime.summary import read_summary

    s = read_summary(recording.parent)
    if s is None:
        return None
    try:
        return resolve(RunSpec(s["scenario"], s["condition"], s["seed"], s["run_id"], recording.parent)).setup
    except Exception:
        return None


def recorded_humans(recording: Path) -> tuple[str, ...]:
    """The agents people played in a recorded run (its summary.json's pages), else none."""
    from ..runtime.summary import read_summary

    pages = (read_summary(recording.parent) or {}).get("human_pages")
    return tuple(pages) if isinstance(pages, dict) else ()


__all__ = ["ViewService", "ViewError", "Timeline", "replay_setup", "recorded_humans", "recording_path", "load_recording", "live_bus",
           "field_of", "scene_info"]
