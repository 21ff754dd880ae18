"""The launcher: a whole run, each service in its own process, supervised.

With no ``--connect`` it opens an embedded Zenoh router on a free loopback port
(nothing to install) that admits only the run's own users, with passwords drawn
for this run and the run's access control (``services.runtime.security``); each child
is given the path of its own 0600 credentials file, never a password on its
command line.  With ``--connect ENDPOINT`` the services join that router
instead (with the credentials of a dictionary file if one is given), after
checking that no service of the same run id is live there.  It restarts a
crashed agent, person's page, perception, recorder or
gateway (each resumes: agents and perception from their checkpoints, while
the lockstep world waits for them), fails the run at once with one line when
a process cannot come back (no restart left, or it died before joining),
stops everything cleanly on Ctrl-C, prints each tick as it completes, and
writes ``summary.json`` beside the recording: per tick, which agent had no
decision of its own and which service was down, and why.  Its children die
with it (Linux parent-death signal, ``procs.spawn``).  ``inproc`` runs the
same services as tasks of one process on an in-process bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field

from pcm_lib import topics
from pcm_lib.messages import MessageError, Status, WorldState
from pcm_lib.simulation import TickRecord
from pcm_lib.trajectory import Trajectory

from ..agent.human import HttpPortError, HumanService, http_port_error
from ..agent.service import AgentService, write_atomic
from .bus import Hub, InProcBus, ZenohBus, open_router, zenoh_config
from ..tools.foxglove import foxglove_tap
from .node import RunSpec, physical_robots, resolve
from ..perception.service import PerceptionService
from .procs import free_port, free_udp_port, reap, spawn
from .recorder import McapLog, recording_files, recording_info
from .security import (LAUNCHER_USER, RunCredentials, client_credentials, dictionary_users, run_router_config,
                       service_user)
from ..world.service import WorldService


def check_http_port(port: int, option: str = "--http-port") -> None:
    """Fail now, before anything starts, if a page cannot have ``port`` (0: any port will do);
    ``option`` names the port's option in the one line."""
    if not port:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the page's server binds it
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise port_error(port, exc, option) from None


def port_error(port: int, exc: OSError, option: str) -> HttpPortError:
    """The one line of a page's port that cannot be listened on, naming its option."""
    return HttpPortError(str(http_port_error(port, exc)).replace("--http-port", option, 1))


def launched_services(agents: list[str], humans: tuple[str, ...] = (),
                      physical: tuple[str, ...] = ()) -> list[tuple[str, str, str | None]]:
    """(process name, service kind, agent id) of every process a run starts, in start order.

    An agent played by a person is a 'human' service in its place; a physical
    body has a gateway besides its agent.  The world comes last: it starts the
    clock once the others are alive.
    """
    return ([("recorder", "recorder", None), ("perception", "perception", None)]
            + [(f"gateway:{b}", "gateway", b) for b in agents if b in physical]
            + [(f"{'human' if a in humans else 'agent'}:{a}", "human" if a in humans else "agent", a)
               for a in agents] + [("world", "world", None)])


class TickTable:
    """Prints one line per tick once its state and every acting agent's diagnostics are in.

    Up to ``WIDE_UP_TO`` agents, five columns each (fe, valence, move, x, y); beyond,
    a compact form: one 9-character cell per agent, its move's initial and its
    valence (a line of 5 + 10 N characters: 65 for six agents, 165 for sixteen;
    ``trajectory.json`` keeps every value).  A person's line waits for its move
    and the valence it expressed with it; a valence that never came is '-'.
    """

    WIDE_UP_TO = 4
    CELL = 9

    def __init__(self, agents: list[str], quiet: bool = False, humans: tuple[str, ...] = (),
                 trajectory: Trajectory | None = None):
        """``trajectory``: where the messages fed go (default: a new one of these agents)."""
        self.agents = agents
        self.humans = set(humans)
        self.quiet = quiet
        self.trajectory = trajectory if trajectory is not None else Trajectory(agents=agents)
        self.printed = -1
        if not quiet:
            print("\n".join(self.header(agents)), flush=True)

    @classmethod
    def header(cls, agents: list[str]) -> list[str]:
        """The table's heading lines for these agents."""
        if len(agents) <= cls.WIDE_UP_TO:
            head = ["tick"] + [f"{a}.{k}" for a in agents for k in ("fe", "valence", "move", "x", "y")]
            return [" ".join(f"{h:>13}" for h in head)]
        legend = ("# each cell: the agent's move (s stay, f forward, l left, r right, b back; "
                  "t a person's move timed out, - no diagnostics) and its valence ('-' none expressed)")
        return [legend, " ".join([f"{'tick':>5}"] + [f"{a[-cls.CELL:]:>{cls.CELL}}" for a in agents])]

    @classmethod
    def line(cls, tick: int, cells: list[tuple[float | None, float | None, str, float, float]]) -> str:
        """One tick's line from each agent's (fe or None, valence or None, move, x, y)."""
        if len(cells) <= cls.WIDE_UP_TO:
            out = [f"{tick:13d}"]
            for fe, valence, move, x, y in cells:
                if move == "absent":
                    out += [f"{'-':>13}"] * 2 + [f"{'absent':>13}"]
                elif fe is None:  # a person: no free energy, only what it expressed and did
                    out += [f"{'(human)':>13}", f"{'-':>13}" if valence is None else f"{valence:13.6f}",
                            f"{move:>13}"]
                else:
                    out += [f"{fe:13.6f}", f"{valence:13.6f}", f"{move:>13}"]
                out += [f"{x:13.4f}", f"{y:13.4f}"]
            return " ".join(out)
        out = [f"{tick:5d}"]
        for fe, valence, move, _, _ in cells:
            out.append(f"{'-':>{cls.CELL}}" if move == "absent" else
                       f"{move[:1]}{'-':>{cls.CELL - 2}}".rjust(cls.CELL) if valence is None else
                       f"{move[:1]}{valence:+{cls.CELL - 2}.3f}".rjust(cls.CELL))
        return " ".join(out)

    def feed(self, key: str, payload: bytes) -> None:
        if self.trajectory.feed(key, payload):
            self._flush()

    def add(self, rec: TickRecord) -> None:
        """One tick of the pure loop (``simulation.run``'s ``on_tick``)."""
        self.trajectory.add(rec)
        self._flush()

    @property
    def rows(self) -> list[dict]:
        """The printed ticks as trajectory.json has them."""
        return [self.trajectory.json_row(t) for t in range(self.printed + 1)]

    def _flush(self, force: bool = False) -> None:
        traj = self.trajectory
        while True:
            t = self.printed + 1
            tk = traj.ticks.get(t)
            if tk is None or tk.poses is None:
                return
            have = {a for a, at in tk.agents.items() if at.diagnosed}
            moved = {a for a, at in tk.agents.items() if at.move is not None}
            said = {a for a, at in tk.agents.items() if at.valence is not None}
            # an agent that acted at t has its diagnostics (a person: its valence and move) of t on the way
            expected = set(tk.acted) if tk.ended else set(self.agents)
            if not force and not all((a in moved and a in said) if a in self.humans else (a in have)
                                     for a in expected):
                return
            row = traj.json_row(t)
            cells = []
            for a in self.agents:
                x, y, _ = tk.poses[a]
                r = row[a]
                if r is None and a in self.humans:  # a person who sent no move in time
                    cells.append((None, tk.agents[a].valence if a in said else None, "timed out", x, y))
                    continue
                cells.append((r["fe"], r["valence"], r["move"], x, y) if r else (None, None, "absent", x, y))
            if not self.quiet:
                print(self.line(t, cells), flush=True)
            self.printed = t

    def finish(self) -> None:
        self._flush(force=True)


RESTARTABLE = ("agent:", "human:", "gateway:", "perception", "recorder")


@dataclass
class Proc:
    name: str
    argv: list[str]
    process: asyncio.subprocess.Process | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)
    joined: bool = False  # its liveliness token appeared since its latest start
    token: str | None = None  # the name of its liveliness token


def exit_reason(rc: int) -> str:
    return f"killed by signal {-rc}" if rc < 0 else f"exited with {rc}"


def token_name(proc_name: str) -> str | None:
    """The liveliness token a launched process announces (None: a simulated robot has none)."""
    kind, _, who = proc_name.partition(":")
    if kind in ("agent", "human"):
        return who
    if kind == "gateway":
        return topics.gateway(who)
    return None if kind == "robot" else kind


def live_services(endpoint: str, run_id: str, client: dict | None = None, timeout_s: float = 2.0) -> list[str]:
    """The services of ``run_id`` whose liveliness token is on the router at ``endpoint``
    (``client``: the launcher's ``user``/``password``, for a router that asks for them)."""
    with ZenohBus(zenoh_config(connect=endpoint, **(client or {}))) as bus:
        return sorted({key.rsplit("/", 1)[-1] for key in bus.alive_now(topics.all_alive(run_id), timeout_s)})


class Launcher:
    def __init__(self, spec: RunSpec, connect: str | None = None, max_restarts: int = 3, quiet: bool = False,
                 user: str | None = None, credentials: str | None = None, view_port: int | None = None,
                 start_timeout_s: float = 120.0):
        """``credentials`` (with ``connect``): a ``user:password`` file for the launcher (``user``,
        default 'launcher'); when it holds the other users too, each child gets its own line.
        ``view_port``: serve the live view of this run there (0: any free port), as a spectator.
        ``start_timeout_s``: how long every service may take to come up before the world starts (a crowd
        of processes importing numpy and zenoh on a loaded 2-core machine takes over 30 s)."""
        self.spec = spec
        self.view_port = view_port
        self.connect = connect
        self.credentials = credentials
        # the launcher's own user and password (None: an anonymous client of an open router)
        self.client = client_credentials(user, credentials, LAUNCHER_USER) if connect is not None else None
        self.creds: RunCredentials | None = None
        self.max_restarts = max_restarts
        self.start_timeout_s = start_timeout_s
        self.quiet = quiet
        setup, self.initial = resolve(spec)  # refuse a bad scenario before starting anything
        self.setup = setup
        self.robots = physical_robots(spec, setup)
        self.robot_addresses: dict[str, str] = {}
        self.agents = list(setup.scene.names[: setup.scene.n_agents])
        self.humans = setup.humans
        self.pages: dict[str, str] = {}
        self.iterations = setup.iterations
        self.procs: dict[str, Proc] = {}
        self.statuses: dict[str, Status] = {}
        self.recording_errors: list[str] = []  # each failed Status of a recorder: why its file stopped
        self.interrupted = False
        self.failure: str | None = None  # the one line saying which process could not come back
        self.world_done = False
        self.finishing = False  # the world's final state was heard: services now end on their own
        self.state_times: dict[int, float] = {}  # when each tick's state was first heard
        self.outages: list[dict] = []  # {"service", "start", "end", "why"}: a service without its token

    def _argv(self, kind: str, endpoint: str, agent: str | None = None) -> list[str]:
        s = self.spec
        extra: list[str] = []
        if kind == "human":
            port = s.http_port if (s.http_port and len(self.humans) == 1) else free_port()
            self.pages[agent] = f"http://127.0.0.1:{port}/"
            extra = ["--http-port", str(port), "--human", agent]
        argv = [sys.executable, "-m", "services.cli", "run", s.scenario, "--service", kind, "--condition", s.condition,
                "--seed", str(s.seed), "--run-id", s.run_id, "--out", str(s.out), "--connect", endpoint,
                "--clock", s.clock, "--planner", s.planner, "--deadline", str(s.deadline_s),
                "--period", str(s.period_s)]
        for key, value in s.params:
            argv += ["--param", f"{key}={json.dumps(value)}"]
        if s.robots:
            argv += ["--robots", str(s.robots)]
        if kind == "gateway":
            extra = ["--robot-address", self.robot_addresses[agent]]
        cred = self.creds.file(service_user(kind, agent)) if self.creds is not None else None
        if cred is not None:
            extra += ["--credentials", str(cred)]
        return argv + extra + (["--agent", agent] if agent else [])

    def _fake_robot_argv(self, body: str) -> list[str]:
        """A simulated Cozmo on loopback, put where the scenario starts its body."""
        from ..cozmo_gateway.sim.fake_robot import launch_argv

        argv, self.robot_addresses[body] = launch_argv(self.robots[body], self.initial[self.agents.index(body)],
                                                       self.spec.out / f"truth-{body}.jsonl", free_udp_port)
        return argv

    async def _start(self, p: Proc) -> None:
        p.token = token_name(p.name)
        p.joined = p.token is None
        # a gateway dies of SIGTERM with the launcher, on which it stops its robot's wheels before it exits
        p.process = await spawn(p.argv, signal.SIGTERM if p.name.startswith("gateway:") else signal.SIGKILL)
        p.pids.append(p.process.pid)

    def _on_alive(self, key: str, up: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        (self.alive.add if up else self.alive.discard)(name)
        if name == "world":
            return  # the clock: its exit code says how it ended
        now = time.monotonic()
        open_ = [o for o in self.outages if o["service"] == name and o["end"] is None]
        if up:
            for o in open_:
                o["end"] = now
                print(f"# {name} is back at tick {self._tick_of(now)}", file=sys.stderr, flush=True)
            for p in self.procs.values():
                if p.token == name:
                    p.joined = True
        elif not open_ and not self._ending():
            self.outages.append({"service": name, "start": now, "end": None, "why": "liveliness token lost"})
            print(f"# {name} is down (no liveliness token) at tick {self._tick_of(now)}", file=sys.stderr, flush=True)

    def _ending(self) -> bool:
        """The run is over or failed: tokens going away now are no outage."""
        return self.finishing or self.world_done or self.failure is not None

    def _note_exit(self, p: Proc, rc: int, restarting: bool) -> None:
        why = exit_reason(rc) + (f", restarted ({p.restarts}/{self.max_restarts})" if restarting else "")
        for o in self.outages:
            if o["service"] == p.token and o["end"] is None:
                o["why"] = why if o["why"] == "liveliness token lost" else f"{o['why']}; then {why}"
                return
        if p.token is not None and not self._ending():
            self.outages.append({"service": p.token, "start": time.monotonic(), "end": None, "why": why})

    def _fail(self, line: str) -> None:
        if self.failure is None:
            self.failure = line
            print(f"error: {line}", file=sys.stderr, flush=True)

    async def _check_procs(self) -> int | None:
        """Restart what crashed and can come back, fail the run on what cannot; the world's exit code once it ended."""
        for p in list(self.procs.values()):
            if p.process is None or p.process.returncode is None or len(p.exits) == len(p.pids):
                continue
            rc = p.process.returncode
            p.exits.append(rc)
            if p.name == "world":
                self.world_done = True
                if rc != 0:
                    self._fail(f"world {exit_reason(rc)}: the run cannot go on without its clock")
                return rc
            if self.finishing or self.failure is not None:
                continue
            if not p.name.startswith(RESTARTABLE):
                self._note_exit(p, rc, False)
                self._fail(f"{p.name} {exit_reason(rc)}; it is not restarted")
            elif not p.joined:
                self._note_exit(p, rc, False)
                self._fail(f"{p.name} {exit_reason(rc)} before joining the run; not restarted")
            elif p.restarts >= self.max_restarts:
                self._note_exit(p, rc, False)
                self._fail(f"{p.name} {exit_reason(rc)} with no restart left ({p.restarts} of {self.max_restarts} used)")
            else:
                p.restarts += 1
                self._note_exit(p, rc, True)
                print(f"# {p.name} {exit_reason(rc)}; restarting ({p.restarts}/{self.max_restarts})",
                      file=sys.stderr, flush=True)
                await self._start(p)
        return None

    async def _wait_alive(self, names: set[str], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not names <= self.alive:
            await self._check_procs()
            if self.failure is not None:
                return False
            if time.monotonic() > end:
                self._fail(f"{', '.join(sorted(names - self.alive))} not up after {timeout:.0f} s")
                return False
            await asyncio.sleep(0.02)
        return True

    def _on_state(self, key: str, payload: bytes) -> None:
        try:
            st = WorldState.decode(payload)
        except MessageError:
            return
        if st.sender == "world" and st.run_id == self.spec.run_id:
            self.state_times.setdefault(st.tick, time.monotonic())
            self.finishing = self.finishing or st.done

    async def run(self) -> int:
        s = self.spec
        if self.humans and len(self.humans) == 1:
            check_http_port(s.http_port)
        if self.view_port:
            check_http_port(self.view_port, "--view-port")
        endpoint = self.connect
        cred_dir = s.out / "credentials"
        if endpoint is not None:
            live = live_services(endpoint, s.run_id, self.client)
            if live:
                print(f"error: run id {s.run_id!r} is live on {endpoint} already ({', '.join(live)}); "
                      "choose another --run-id", file=sys.stderr, flush=True)
                return 2
        s.out.mkdir(parents=True, exist_ok=True)
        for stale in (s.out / "checkpoints").glob("*.json"):  # a new run starts from its priors
            stale.unlink()
        for stale in recording_files(s.out / "run.mcap"):  # and its recording from nothing
            stale.unlink()
        with contextlib.ExitStack() as stack:  # closed in reverse: the bus, the router, the credentials files
            if endpoint is None:
                port = free_port()
                self.creds = RunCredentials.generate(cred_dir, self.agents, list(self.robots))
                stack.callback(self.creds.remove)
                stack.enter_context(open_router(run_router_config(f"tcp/127.0.0.1:{port}", s.run_id, self.agents,
                                                                  list(self.robots), self.creds.files["router"])))
                endpoint = f"tcp/127.0.0.1:{port}"
            elif self.credentials is not None and len(dictionary_users(self.credentials)) > 1:
                self.creds = RunCredentials.from_dictionary(cred_dir, self.credentials)
                stack.callback(self.creds.remove)
            if not self.quiet:
                view = self.creds.file("view") if self.creds is not None else None
                print(f"# router {endpoint}; watch live: pcm view {s.scenario} --condition {self.setup.condition} "
                      f"--seed {s.seed} --connect {endpoint} --run-id {s.run_id}"
                      + (f" --credentials {view}" if view else ""), flush=True)
                estop = self.creds.file("estop") if self.creds is not None else None
                if self.robots and estop:
                    print(f"# emergency stop: pcm estop --connect {endpoint} --credentials {estop}", flush=True)
            client = self.client if self.client is not None else self.creds.client(LAUNCHER_USER)
            bus = stack.enter_context(ZenohBus(zenoh_config(connect=endpoint, **client)))
            table, started, world_rc = await self._run_services(bus, endpoint, client)
        ticks = self._ticks(table.trajectory)
        incidents = tick_incidents(table.trajectory, self.iterations, self.humans, self._spans())
        completed = (world_rc == 0 and not self.interrupted and self.failure is None and ticks == self.iterations
                     and not any(i["no_decision"] or i["waited_in_vain"] for i in incidents)
                     and not self.recording_errors)
        for why in self.recording_errors:
            print(f"error: recording failed: {why}", file=sys.stderr, flush=True)
        if not self._write_summary(started, ticks, completed, endpoint, table, incidents):
            completed = False
        if self.interrupted:
            return 130
        if not completed and self.failure is None and not self.quiet:
            print(f"# not completed: {self._shortfall(ticks, incidents)}", file=sys.stderr, flush=True)
        return 0 if completed else 1

    async def _run_services(self, bus: ZenohBus, endpoint: str, client: dict) -> tuple[TickTable, float, int | None]:
        """Start every process, supervise them until the world ends (or the run fails or is stopped), then
        stop them: the tick table, the start time and the world's exit code (None: it did not end)."""
        s = self.spec
        loop = asyncio.get_running_loop()
        self.alive: set[str] = set()
        table = TickTable(self.agents, self.quiet, self.humans)
        bus.watch_alive(topics.all_alive(s.run_id), self._on_alive)
        bus.subscribe(topics.world_state(s.run_id), self._on_state)
        bus.subscribe(topics.world_state(s.run_id), table.feed)
        bus.subscribe(f"{topics.root(s.run_id)}/agent/*/diagnostics", table.feed)
        if self.humans:
            bus.subscribe(topics.all_moves(s.run_id), table.feed)
            bus.subscribe(topics.all_valences(s.run_id), table.feed)
        bus.subscribe(f"{topics.root(s.run_id)}/status/*", self._on_status)
        view = await self._start_view(endpoint, client, loop) if self.view_port is not None else None
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, lambda: (setattr(self, "interrupted", True), stop.set()))
        started = time.time()
        world_rc: int | None = None
        try:
            for body, r in self.robots.items():
                if r.fake:
                    self.procs[f"robot:{body}"] = Proc(f"robot:{body}", self._fake_robot_argv(body))
                    await self._start(self.procs[f"robot:{body}"])
                else:
                    self.robot_addresses[body] = r.address
            for name, kind, agent in launched_services(self.agents, self.humans, tuple(self.robots)):
                needed = {"recorder", "perception", *self.agents, *(topics.gateway(b) for b in self.robots)}
                if kind == "world" and not await self._wait_alive(needed, self.start_timeout_s):
                    break
                self.procs[name] = Proc(name, self._argv(kind, endpoint, agent))
                await self._start(self.procs[name])
            else:
                world_rc = await self._supervise(stop)
            table.finish()
        finally:
            await self._shutdown()
            if view is not None:
                await view[0].stop()
                view[1].close()
        return table, started, world_rc

    async def _start_view(self, endpoint: str, client: dict, loop) -> tuple:
        """The live view of this run on ``view_port``, listening as the spectator (the 'view' user
        when the run has credentials); (the view, its bus)."""
        from ..ui.view import ViewService

        who = self.creds.client("view") if self.creds is not None and self.creds.file("view") else client
        vbus = ZenohBus(zenoh_config(connect=endpoint, **who), loop)
        view = ViewService(vbus, self.spec.run_id, self.setup, chosen_by="this run",
                           minds=[a for a in self.agents if a not in self.humans])
        view.replay_dir = str(self.spec.out)
        try:
            url = await view.start(self.view_port)
        except OSError as exc:
            vbus.close()
            raise port_error(self.view_port, exc, "--view-port") from None
        print(f"# view: open {url} (the live view of this run)", flush=True)
        return view, vbus

    def _on_status(self, key: str, payload: bytes) -> None:
        try:
            st = Status.decode(payload)
        except MessageError:
            return
        name = key.rsplit("/", 1)[-1]  # a status speaks only for the service whose key it is on
        if not (st.run_id == self.spec.run_id and st.service == st.sender == name):
            return
        self.statuses[st.service] = st
        if st.service == "recorder" and st.state == "failed" and st.detail not in self.recording_errors:
            self.recording_errors.append(st.detail)

    def _ticks(self, traj: Trajectory) -> int:
        """Ticks played to their end (the next state was heard)."""
        world = self.statuses.get("world")
        if world is not None and world.state == "done":
            return world.tick
        return sum(1 for t in range(self.iterations) if t in traj.ticks and traj.ticks[t].ended)

    async def _supervise(self, stop: asyncio.Event) -> int | None:
        """Until the world finishes: restart what crashed; return the world's exit code (None: stopped)."""
        while not stop.is_set():
            rc = await self._check_procs()
            if rc is not None:
                return rc
            if self.failure is not None:
                return None
            try:
                await asyncio.wait_for(stop.wait(), 0.05)
            except asyncio.TimeoutError:
                pass
        return None

    async def _shutdown(self) -> None:
        """Let services finish (they see the world's 'done'), then stop the rest; the recorder last."""
        self.world_done = True
        abort = self.interrupted or self.failure is not None
        others = [p for n, p in self.procs.items() if n != "recorder" and not n.startswith("robot:")]
        await self._reap(others, grace=5.0 if not abort else 0.0)
        # simulated robots last: their gateways have stopped them and let go
        await self._reap([p for n, p in self.procs.items() if n.startswith("robot:")], grace=0.0)
        rec = self.procs.get("recorder")
        if rec is not None:
            await asyncio.sleep(0.2 if not abort else 0.0)  # the last messages reach it
            await self._reap([rec], grace=0.0)

    async def _reap(self, procs: list[Proc], grace: float) -> None:
        """Give ``procs`` ``grace`` s in all to end on their own, then stop each (procs.reap)."""
        end = time.monotonic() + grace
        for p in procs:
            if p.process is None:
                continue
            await reap(p.process, max(0.0, end - time.monotonic()))
            if len(p.exits) < len(p.pids):
                p.exits.append(p.process.returncode)

    def _tick_of(self, t: float) -> int:
        """The tick being played at launcher time ``t`` (-1: before tick 0)."""
        ticks = [k for k, at in self.state_times.items() if at <= t]
        return max(ticks) if ticks else -1

    def _spans(self) -> list[dict]:
        """The outages, each with the ticks it spanned."""
        end = time.monotonic()
        return [{"service": o["service"], "why": o["why"], "from_tick": self._tick_of(o["start"]),
                 "to_tick": self._tick_of(o["end"] if o["end"] is not None else end),
                 "seconds": round((o["end"] if o["end"] is not None else end) - o["start"], 3),
                 "came_back": o["end"] is not None} for o in self.outages]

    def _shortfall(self, ticks: int, incidents: list[dict]) -> str:
        bad = [i["tick"] for i in incidents if i["no_decision"] or i["waited_in_vain"]]
        parts = [f"{ticks} of {self.iterations} ticks"] if ticks != self.iterations else []
        if bad:
            parts.append(f"{len(bad)} ticks without every agent's decision or service (first {bad[0]})")
        return "; ".join(parts) or "the world did not finish"

    def _write_summary(self, started: float, ticks: int, completed: bool, endpoint: str, table: TickTable,
                       incidents: list[dict]) -> bool:
        """summary.json and trajectory.json, each whole or not at all; False (and one line) if not written."""
        summary = run_summary(
            self.spec, "zenoh", self.iterations, ticks, completed, incidents, started, endpoint=endpoint,
            processes={n: {"pids": p.pids, "exit_codes": p.exits, "restarts": p.restarts} for n, p in self.procs.items()},
            interrupted=self.interrupted, failure=self.failure, outages=self._spans(),
            rejected_by_schema={n: st.rejected for n, st in self.statuses.items()}, human_pages=self.pages,
            recording_errors=self.recording_errors)
        return write_outputs(self.spec.out, summary, table.rows)


def tick_incidents(traj: Trajectory, iterations: int, humans: tuple[str, ...] = (),
                   spans: list[dict] = ()) -> list[dict]:
    """Per tick with anything amiss: agents without a decision of their own (and why), services down.

    ``spans``: the outages (service, why, from_tick, to_tick) of the run's processes.
    """
    out = []
    for t in range(iterations):
        tk = traj.ticks.get(t)
        down_now = {sp["service"]: sp["why"] for sp in spans if sp["from_tick"] <= t <= sp["to_tick"]}
        if tk is None or not tk.ended:
            if (tk is not None and tk.poses is not None) or t == 0:
                out.append({"tick": t, "no_decision": {a: "the tick never ended" for a in traj.agents},
                            "timed_out_humans": [], "waited_in_vain": [], "down": down_now})
            break
        acted = set(tk.acted)
        no_decision = {a: (f"{a} down: {down_now[a]}" if a in down_now else "no move before the deadline")
                       for a in traj.agents if a not in acted and a not in humans}
        timed_out = [a for a in traj.agents if a not in acted and a in humans]
        if no_decision or timed_out or tk.down or down_now:
            out.append({"tick": t, "no_decision": no_decision, "timed_out_humans": timed_out,
                        "waited_in_vain": list(tk.down), "down": down_now})
    return out


def run_summary(spec: RunSpec, transport: str, iterations: int, ticks: int, completed: bool, incidents: list[dict],
                started: float, *, endpoint: str | None = None, processes: dict | None = None,
                interrupted: bool = False, failure: str | None = None, outages: list[dict] = (),
                rejected_by_schema: dict | None = None, human_pages: dict | None = None,
                recording_errors: list[str] = (), recorded: bool = True) -> dict:
    """summary.json: one layout for every transport (docs/reliability.md, "summary.json").

    ``processes`` defaults to this process alone (``inproc``, ``direct``);
    ``rejected_by_schema``: per service, its rejected messages by schema;
    ``recorded``: the run wrote run.mcap (its files are listed in ``recordings``).
    """
    rejected_by_schema = rejected_by_schema or {}
    return {
        "scenario": spec.scenario, "condition": spec.condition, "seed": spec.seed, "run_id": spec.run_id,
        "transport": transport, "endpoint": endpoint, "clock": spec.clock,
        "processes": processes if processes is not None else {
            "launcher": {"pids": [os.getpid()], "exit_codes": [], "restarts": 0}},
        "ticks_completed": ticks, "iterations": iterations, "completed": completed,
        "interrupted": interrupted, "failure": failure,
        "incidents": incidents, "outages": list(outages),
        "messages_rejected": {name: sum(by.values()) for name, by in rejected_by_schema.items()},
        "human_pages": human_pages or {}, "rejected_by_schema": rejected_by_schema,
        "recordings": recordings_of(spec.out) if recorded else [], "recording_errors": list(recording_errors),
        "wall_time_s": round(time.time() - started, 3),
    }


def recordings_of(out) -> list[dict]:
    """The run's MCAP files present now, in order, as the standard reader reads them back."""
    return [recording_info(f) for f in recording_files(out / "run.mcap")]


def write_outputs(out, summary: dict, rows: list[dict]) -> bool:
    """summary.json and trajectory.json atomically; False, with one line, if the disk refuses them."""
    try:
        write_atomic(out / "summary.json", json.dumps(summary, indent=1))
        write_atomic(out / "trajectory.json", json.dumps(rows))
    except OSError as exc:
        print(f"error: cannot write the run's summary in {out}: {exc.strerror or exc}", file=sys.stderr, flush=True)
        return False
    return True


async def run_inproc(spec: RunSpec, quiet: bool = False, record: bool = True,
                     scripts: dict[str, list[tuple[str, float]]] | None = None,
                     taps: list | None = None) -> tuple[int, list[dict]]:
    """The same services as tasks of this process, over an in-process bus.

    ``record=False`` (batch experiments) writes no file at all.  ``scripts``
    puts a scripted person (``HumanService``) in place of the named agents.
    ``taps`` see every message published.
    """
    setup, initial = resolve(spec)
    if physical_robots(spec, setup):
        raise ValueError("robots need their gateway processes: run physical bodies with the zenoh transport")
    loop = asyncio.get_running_loop()
    hub = Hub()
    mcap = None
    if record:
        spec.out.mkdir(parents=True, exist_ok=True)
        for stale in recording_files(spec.out / "run.mcap"):  # a new run records from nothing
            stale.unlink()
        mcap = McapLog(spec.out / "run.mcap")
        mcap.derived = foxglove_tap(setup)
        hub.taps.append(mcap.write)
    scripts = scripts or {}
    table = TickTable(list(setup.scene.names[: setup.scene.n_agents]), quiet, tuple(scripts))
    hub.taps.append(table.feed)
    hub.taps.extend(taps or [])
    buses = []

    def bus() -> InProcBus:
        buses.append(InProcBus(hub, loop))
        return buses[-1]

    started = time.time()
    world = WorldService(bus(), spec.run_id, setup, initial, spec.clock, spec.deadline_s, spec.period_s)
    services = [PerceptionService(bus(), spec.run_id, setup)] + [
        HumanService(bus(), spec.run_id, setup, a, initial, spec.clock, spec.deadline_s, script=scripts[a])
        if a in scripts else AgentService(bus(), spec.run_id, setup, a, initial, spec.seed, None, planner=spec.planner)
        for a in setup.scene.names[: setup.scene.n_agents]
    ]
    try:
        tasks = [asyncio.ensure_future(sv.run()) for sv in services]
        await asyncio.sleep(0)
        await world.run()
        ticks = world.ticks_done
        await asyncio.wait_for(asyncio.gather(*tasks), 10.0)
    finally:
        for sv in [world, *services]:
            sv.close()
        for b in buses:
            b.close()
        if mcap is not None:
            mcap.close()
    table.finish()
    # a scripted person always acts; an agent without its move at a tick (real time: late) voids completion
    incidents = tick_incidents(table.trajectory, setup.iterations, tuple(scripts))
    completed = ticks == setup.iterations and not any(i["no_decision"] or i["waited_in_vain"] for i in incidents)
    if not record:
        return (0 if completed else 1), table.rows
    errors = [mcap.error] if mcap.error else []
    for why in errors:
        print(f"error: recording failed: {why}", file=sys.stderr, flush=True)
    completed = completed and not errors
    summary = run_summary(spec, "inproc", setup.iterations, ticks, completed, incidents, started,
                          rejected_by_schema={sv.name: dict(sv.rejected) for sv in [world, *services]},
                          recording_errors=errors)
    if not write_outputs(spec.out, summary, table.rows):
        completed = False
    return (0 if completed else 1), table.rows


def new_run_id() -> str:
    return uuid.uuid4().hex[:12]


__all__ = ["Launcher", "launched_services", "run_inproc", "new_run_id", "run_summary", "tick_incidents"]
