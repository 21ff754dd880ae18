"""``pcm view``: a spectator's page of a run, live from the bus or replayed from run.mcap.

It reads the same topics as the recorder (world states, valences, diagnostics)
and draws the arena from above: every body at its true pose, each agent's field
of view, its expressed valence as a colour, its trail, and running plots of FE
and valence per agent.  A time slider scrubs through the ticks seen so far (or
the whole recording).  Live, it follows one run at a time.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, MessageError, ValenceMsg, WorldState
from pcm_lib.scenario import Setup

from ..runtime.bus import Bus
from ..runtime.recorder import read_messages
from .web import WebFront


class Timeline:
    """Per tick: poses of every entity, and per agent its valence, FE and move."""

    def __init__(self) -> None:
        self.ticks: dict[int, dict] = {}
        self.run_id: str | None = None
        self.done = False

    def _tick(self, t: int) -> dict:
        return self.ticks.setdefault(t, {"tick": t, "poses": {}, "valence": {}, "fe": {}, "move": {}})

    def feed(self, key: str, payload: bytes) -> bool:
        try:
            if key.endswith("/world/state"):
                st = WorldState.decode(payload)
                if st.sender != "world":
                    return False
                self.run_id = self.run_id or st.run_id
                if st.done:
                    self.done = True
                else:
                    self._tick(st.tick)["poses"] = {n: list(p) for n, p in st.poses.items()}
            elif key.endswith("/valence"):
                v = ValenceMsg.decode(payload)
                if not v.agent == v.sender == topics.agent_of(key):
                    return False
                self._tick(v.tick)["valence"][v.agent] = v.valence
            elif key.endswith("/diagnostics"):
                d = Diagnostics.decode(payload)
                if not d.agent == d.sender == topics.agent_of(key):
                    return False
                row = self._tick(d.tick)
                row["fe"][d.agent] = d.fe
                row["move"][d.agent] = d.move
            else:
                return False
        except MessageError:
            return False
        return True

    def frames(self) -> list[dict]:
        return [self.ticks[t] for t in sorted(self.ticks) if self.ticks[t]["poses"]]


def scene_info(setup: Setup | None) -> dict:
    """Footprints (length, width) of every body and the field of view, for drawing."""
    if setup is None:
        return {"bodies": {}, "fov_h_deg": 90.0, "agents": []}
    sc = setup.scene
    bodies = {}
    for name, body in zip(sc.names, sc.bodies):
        lo, hi = body.vertices.min(axis=0), body.vertices.max(axis=0)
        bodies[name] = [float(hi[0] - lo[0]), float(hi[1] - lo[1])]
    return {"bodies": bodies, "fov_h_deg": sc.params.fov_h_deg, "agents": list(sc.names[: sc.n_agents]),
            "view_range_m": min(1.0, sc.params.far_units * sc.params.unit_m)}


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
    return path


def load_recording(path: Path) -> Timeline:
    """Every tick of a recording; a file that is not a pcm recording is refused."""
    timeline = Timeline()
    try:
        for key, _, _, data in read_messages(path):
            timeline.feed(key, data)
    except Exception as exc:  # whatever the mcap reader makes of a file that is no mcap
        raise ViewError(f"--replay {path}: not a pcm recording (not MCAP: {exc})") from None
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
    '*', the first whose world state it sees; it says which, and that it is
    waiting until that run's first state arrives.  Other runs on the same
    router are ignored.
    """

    def __init__(self, bus: Bus | None, run_id: str, setup: Setup | None, replay: Path | None = None):
        self.bus = bus
        self.run_id = run_id
        self.following = None if run_id == "*" else run_id
        self.others: set[str] = set()
        self.timeline = load_recording(replay) if replay is not None else Timeline()
        self.info = scene_info(setup)
        self.replay = replay
        self.web = WebFront("view.html", None, self.snapshot)

    def _label(self) -> str:
        """What the page shows as the run: its id, how it was chosen, or that it is awaited."""
        if self.replay is not None:
            return self.timeline.run_id or self.run_id
        if self.following is None:
            return "waiting for a run to start (the first one seen will be followed)"
        how = "named by --run-id" if self.run_id != "*" else "the first run seen"
        if not self.timeline.frames():
            return f"{self.following} ({how}; waiting for it to start)"
        return f"{self.following} ({how})"

    def snapshot(self) -> dict:
        return {"info": self.info, "frames": self.timeline.frames(), "live": self.replay is None,
                "done": self.timeline.done, "run_id": self._label(), "following": self.following,
                "waiting": self.replay is None and not self.timeline.frames(), "other_runs": sorted(self.others)}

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
        if self.timeline.feed(key, payload) and key.endswith("/world/state"):
            asyncio.get_running_loop().create_task(self.web.broadcast(self.snapshot()))

    async def run(self, http_port: int = 0, until_done: bool = False) -> None:
        if self.replay is None:
            root = topics.root(self.run_id) if self.run_id != "*" else "pcm/*"
            for suffix in ("world/state", "agent/*/valence", "agent/*/diagnostics"):
                self.bus.subscribe(f"{root}/{suffix}", self._on_any)
        url = await self.web.start("127.0.0.1", http_port)
        print(f"# view: open {url}", flush=True)
        try:
            while not (until_done and self.timeline.done):
                await asyncio.sleep(0.2)
        finally:
            await self.web.stop()


def replay_setup(recording: Path):
    """The scenario of a recording, from the summary.json the launcher leaves beside it."""
    from ..runtime.node import RunSpec, resolve

    summary = recording.parent / "summary.json"
    if not summary.exists():
        return None
    s = json.loads(summary.read_text())
    try:
        return resolve(RunSpec(s["scenario"], s["condition"], s["seed"], s["run_id"], recording.parent))[0]
    except Exception:
        return None


__all__ = ["ViewService", "ViewError", "Timeline", "replay_setup", "recording_path", "load_recording", "live_bus"]
