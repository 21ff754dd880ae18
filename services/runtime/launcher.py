"""The launcher: a whole run, each service in its own process, supervised.

With no ``--connect`` it opens an embedded Zenoh router on a free loopback port
(or where the robots file's ``[router] listen`` says, ``cozmo_gateway.robot_launch``;
nothing to install) that admits only the run's own users, with passwords drawn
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
decision of its own, whose records disagree with what happened or come from
another mind than the one launched (``integrity``), which service was down,
and why.  Its children die with it (Linux parent-death signal, ``procs.spawn``).

The launcher only wires the run's parts: the processes' supervision
(``supervisor``), the terminal's table (``tick_table``), the summary
(``summary``), what a run with robots adds (``cozmo_gateway.robot_launch``);
``inproc`` runs the same services as tasks of one process on an in-process bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import socket
import sys
import time
import uuid

from pcm_lib import topics
from pcm_lib.messages import MessageError, Status, WorldState
from pcm_lib.trajectory import Trajectory

from ..agent.identity import run_minds
from ..agent.person_page import HttpPortError, http_port_error
from .bus import ZenohBus, open_router, zenoh_config
from .integrity import RecordCheck
from .node import Resolved, RunSpec, physical_robots, resolve
from .procs import free_port, free_udp_port
from .recorder import clear_recording
from ..cozmo_gateway.robot_launch import (announce_robots, launched_bodies, robot_stops, router_endpoints,
                                          start_timeout, stops_line, with_robot_stops)
from .security import (LAUNCHER_USER, RunCredentials, client_credentials, dictionary_users, run_router_config,
                       service_user)
from .summary import run_summary, shortfall, tick_incidents, undecided_ticks, write_outputs
from .supervisor import Supervisor
from .tick_table import TickTable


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


def live_services(endpoint: str, run_id: str, client: dict | None = None, timeout_s: float = 2.0) -> list[str]:
    """The services of ``run_id`` whose liveliness token is on the router at ``endpoint``
    (``client``: the launcher's ``user``/``password``, for a router that asks for them)."""
    with ZenohBus(zenoh_config(connect=endpoint, **(client or {}))) as bus:
        return sorted({key.rsplit("/", 1)[-1] for key in bus.alive_now(topics.all_alive(run_id), timeout_s)})


class Launcher:
    """One run of ``spec``, a process per service, on an embedded router or the one at ``connect``."""

    def __init__(self, spec: RunSpec, connect: str | None = None, max_restarts: int = 3, quiet: bool = False,
                 user: str | None = None, credentials: str | None = None, view_port: int | None = None,
                 start_timeout_s: float = 120.0, resolved: Resolved | None = None):
        """``credentials`` (with ``connect``): a ``user:password`` file for the launcher (``user``,
        default 'launcher'); when it holds the other users too, each child gets its own line.
        ``view_port``: serve the live view of this run there (0: any free port), as a spectator.
        ``start_timeout_s``: how long every service may take to come up before the world starts (a crowd
        of processes importing numpy and zenoh on a loaded 2-core machine takes over 30 s).
        ``resolved``: the spec's setup, initial poses and deployment, when the caller has them (else read
        here); a bad scenario or robots file is refused here, before anything starts."""
        self.spec = spec
        self.view_port = view_port
        self.connect = connect
        self.credentials = credentials
        # the launcher's own user and password (None: an anonymous client of an open router)
        self.client = client_credentials(user, credentials, LAUNCHER_USER) if connect is not None else None
        self.creds: RunCredentials | None = None
        self.quiet = quiet
        setup, self.initial, deployment = resolved if resolved is not None else resolve(spec)
        self.setup = setup
        self.robots = physical_robots(spec, setup, deployment)
        self.start_timeout_s = start_timeout(self.robots, start_timeout_s)
        self.robot_addresses: dict[str, str] = {}
        self.agents = list(setup.scene.names[: setup.scene.n_agents])
        self.humans = deployment.humans
        self.pages: dict[str, str] = {}
        self.iterations = setup.iterations
        self.statuses: dict[str, Status] = {}
        self.recording_errors: list[str] = []  # each failed Status of a recorder: why its file stopped
        self.interrupted = False
        self.state_times: dict[int, float] = {}  # when each tick's state was first heard
        self.supervisor = Supervisor(max_restarts, self._tick_of)
        # what the run's records say against what happened, by the minds this run launches
        self.records = RecordCheck(run_minds(setup, self.initial, spec.seed, spec.planner, self.humans))

    def _argv(self, kind: str, endpoint: str, agent: str | None = None) -> list[str]:
        """The command line of the service ``kind`` (of ``agent``): the run's options, and its own."""
        s = self.spec
        extra: list[str] = []
        if kind == "human":
            port = s.http_port if (s.http_port and len(self.humans) == 1) else free_port()
            self.pages[agent] = f"http://127.0.0.1:{port}/"
            extra = ["--http-port", str(port), "--human", agent]
        if kind == "gateway":
            extra = ["--robot-address", self.robot_addresses[agent]]
        cred = self.creds.file(service_user(kind, agent)) if self.creds is not None else None
        if cred is not None:
            extra += ["--credentials", str(cred)]
        return service_argv(s, kind, endpoint) + extra + (["--agent", agent] if agent else [])

    def _fake_robot_argv(self, body: str) -> list[str]:
        """A simulated Cozmo on loopback, put where the scenario starts its body."""
        from ..cozmo_gateway.sim.fake_robot import launch_argv

        argv, self.robot_addresses[body] = launch_argv(self.robots[body], self.initial[self.agents.index(body)],
                                                       self.spec.out / f"truth-{body}.jsonl", free_udp_port)
        return argv

    def _on_state(self, key: str, payload: bytes) -> None:
        try:
            st = WorldState.decode(payload)
        except MessageError:
            return
        if st.sender == "world" and st.run_id == self.spec.run_id:
            self.state_times.setdefault(st.tick, time.monotonic())
            self.supervisor.finishing = self.supervisor.finishing or st.done

    async def run(self) -> int:
        """The whole run; its exit code (0 completed, 1 not, 2 refused before starting, 130 stopped)."""
        s = self.spec
        if self.humans and len(self.humans) == 1:
            check_http_port(s.http_port)
        if self.view_port:
            check_http_port(self.view_port, "--view-port")
        if self.connect is not None:
            live = live_services(self.connect, s.run_id, self.client)
            if live:
                print(f"error: run id {s.run_id!r} is live on {self.connect} already ({', '.join(live)}); "
                      "choose another --run-id", file=sys.stderr, flush=True)
                return 2
        clear_recording(s.out)  # a new run's recording starts from nothing
        for stale in (s.out / "checkpoints").glob("*.json"):  # and from its priors
            stale.unlink()
        stop = asyncio.Event()  # Ctrl-C or SIGTERM from here on stops the run as an interruption
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, lambda: (setattr(self, "interrupted", True),
                                                  setattr(self.supervisor, "stopping", True), stop.set()))
        with contextlib.ExitStack() as stack:  # closed in reverse: the bus, the router, the credentials files
            endpoint, self.creds = run_router(stack, s, self.connect, self.credentials, self.agents, list(self.robots))
            if not self.quiet:
                self._announce(endpoint)
            client = self.client if self.client is not None else self.creds.client(LAUNCHER_USER)
            bus = stack.enter_context(ZenohBus(zenoh_config(connect=endpoint, **client)))
            table, started, world_rc = await self._run_services(bus, endpoint, client, stop)
        return self._end(table, started, world_rc, endpoint)

    def _announce(self, endpoint: str) -> None:
        """How to watch the run live, and to stop its robots."""
        s = self.spec
        view = self.creds.file("view") if self.creds is not None else None
        print(f"# router {endpoint}; watch live: pcm view {s.scenario} --condition {self.setup.condition} "
              f"--seed {s.seed} --connect {endpoint} --run-id {s.run_id}"
              + (f" --credentials {view}" if view else ""), flush=True)
        estop = self.creds.file("estop") if self.creds is not None else None
        if self.robots and estop:
            print(f"# emergency stop: pcm estop --connect {endpoint} --credentials {estop}", flush=True)
        announce_robots(s, self.robots, self.agents, self.initial, endpoint, self.creds)

    def _end(self, table: TickTable, started: float, world_rc: int | None, endpoint: str) -> int:
        """The run's outcome, written to summary.json: its exit code."""
        ticks = self._ticks(table.trajectory)
        outages = self.supervisor.spans()
        stops = robot_stops(self.spec.out / "run.mcap") if self.robots else {}
        incidents = with_robot_stops(tick_incidents(table.trajectory, self.iterations, self.humans, outages,
                                                    self.records), stops)
        completed = (world_rc == 0 and not self.interrupted and self.supervisor.failure is None and not stops
                     and ticks == self.iterations and not undecided_ticks(incidents) and not self.recording_errors)
        for why in self.recording_errors:
            print(f"error: recording failed: {why}", file=sys.stderr, flush=True)
        if not self._write_summary(started, ticks, completed, endpoint, table, incidents, outages):
            completed = False
        if self.interrupted:
            return 130
        if not completed and self.supervisor.failure is None and not self.quiet:
            print(f"# not completed: {stops_line(stops) or shortfall(ticks, self.iterations, incidents)}",
                  file=sys.stderr, flush=True)
        return 0 if completed else 1

    async def _run_services(self, bus: ZenohBus, endpoint: str, client: dict,
                            stop: asyncio.Event) -> tuple[TickTable, float, int | None]:
        """Start every process, supervise them until the world ends (or the run fails or ``stop`` is set),
        then stop them: the tick table, the start time and the world's exit code (None: it did not end)."""
        s = self.spec
        loop = asyncio.get_running_loop()
        sup = self.supervisor
        table = TickTable(self.agents, self.quiet, self.humans)
        bus.watch_alive(topics.all_alive(s.run_id), sup.on_alive)
        bus.subscribe(topics.world_state(s.run_id), self._on_state)
        bus.subscribe(topics.world_state(s.run_id), table.feed)
        bus.subscribe(f"{topics.root(s.run_id)}/agent/*/diagnostics", table.feed)
        for key in (topics.world_state(s.run_id), f"{topics.root(s.run_id)}/agent/*/diagnostics",
                    topics.all_minds(s.run_id)):
            bus.subscribe(key, self.records.feed)
        if self.humans:
            bus.subscribe(topics.all_moves(s.run_id), table.feed)
            bus.subscribe(topics.all_valences(s.run_id), table.feed)
        bus.subscribe(f"{topics.root(s.run_id)}/status/*", self._on_status)
        view = None
        if self.view_port is not None:  # as the spectator: the 'view' user when the run has credentials
            who = self.creds.client("view") if self.creds is not None and self.creds.file("view") else client
            vbus = ZenohBus(zenoh_config(connect=endpoint, **who), loop)
            view = await start_view(self.spec, self.setup, self.humans, vbus, self.view_port)
        started = time.time()
        world_rc: int | None = None
        try:
            for body, r in self.robots.items():
                if r.fake:
                    await sup.launch(f"robot:{body}", self._fake_robot_argv(body))
                else:
                    self.robot_addresses[body] = r.address
            for name, kind, agent in launched_services(self.agents, self.humans, launched_bodies(self.robots)):
                needed = {"recorder", "perception", *self.agents, *(topics.gateway(b) for b in self.robots)}
                if stop.is_set() or (kind == "world" and not await sup.wait_alive(needed, self.start_timeout_s)):
                    break
                await sup.launch(name, self._argv(kind, endpoint, agent))
            else:
                world_rc = await sup.supervise(stop)
            table.finish()
        finally:
            await sup.shutdown(self.interrupted)
            if view is not None:
                await view[0].stop()
                view[1].close()
        return table, started, world_rc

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

    def _tick_of(self, t: float) -> int:
        """The tick being played at launcher time ``t`` (-1: before tick 0)."""
        ticks = [k for k, at in self.state_times.items() if at <= t]
        return max(ticks) if ticks else -1

    def _write_summary(self, started: float, ticks: int, completed: bool, endpoint: str, table: TickTable,
                       incidents: list[dict], outages: list[dict]) -> bool:
        """summary.json and trajectory.json, each whole or not at all; False (and one line) if not written."""
        sup = self.supervisor
        summary = run_summary(
            self.spec, "zenoh", self.iterations, ticks, completed, incidents, started, endpoint=endpoint,
            processes=sup.processes(), interrupted=self.interrupted, failure=sup.failure, outages=outages,
            rejected_by_schema={n: st.rejected for n, st in self.statuses.items()}, human_pages=self.pages,
            recording_errors=self.recording_errors)
        return write_outputs(self.spec.out, summary, table.rows)


def service_argv(spec: RunSpec, kind: str, endpoint: str) -> list[str]:
    """The command line of a process of the service ``kind`` of the run ``spec``, joining ``endpoint``
    (the options of the service's own come after)."""
    argv = [sys.executable, "-m", "services.cli", "run", spec.scenario, "--service", kind,
            "--condition", spec.condition, "--seed", str(spec.seed), "--run-id", spec.run_id, "--out", str(spec.out),
            "--connect", endpoint, "--clock", spec.clock, "--planner", spec.planner,
            "--deadline", str(spec.deadline_s), "--period", str(spec.period_s)]
    for key, value in spec.params:
        argv += ["--param", f"{key}={json.dumps(value)}"]
    return argv + (["--robots", str(spec.robots)] if spec.robots else [])


def run_router(stack: contextlib.ExitStack, spec: RunSpec, connect: str | None, credentials: str | None,
               agents: list[str], robots: list[str]) -> tuple[str, RunCredentials | None]:
    """The run's router and its users' credentials files, closed with ``stack``: with no ``connect``, an
    embedded router on a free loopback port with this run's passwords and access control; else the
    router at ``connect``, with each child's own line of a dictionary file of several users, if given."""
    cred_dir = spec.out / "credentials"
    if connect is None:
        listen, local = router_endpoints(spec.robots, free_port)  # a free loopback port unless the robots file says
        creds = RunCredentials.generate(cred_dir, agents, robots)
        stack.callback(creds.remove)
        stack.enter_context(open_router(run_router_config(listen, spec.run_id, agents, robots, creds.files["router"])))
        return local, creds
    if credentials is not None and len(dictionary_users(credentials)) > 1:
        creds = RunCredentials.from_dictionary(cred_dir, credentials)
        stack.callback(creds.remove)
        return connect, creds
    return connect, None


async def start_view(spec: RunSpec, setup, humans: tuple[str, ...], bus: ZenohBus, port: int) -> tuple:
    """The live view of the run on ``port``, listening on ``bus`` as a spectator: (the view, its bus)."""
    from ..ui.view import ViewService

    agents = setup.scene.names[: setup.scene.n_agents]
    view = ViewService(bus, spec.run_id, setup, chosen_by="this run", minds=[a for a in agents if a not in humans],
                       humans=humans)
    view.replay_dir = str(spec.out)
    try:
        url = await view.start(port)
    except OSError as exc:
        bus.close()
        raise port_error(port, exc, "--view-port") from None
    print(f"# view: open {url} (the live view of this run)", flush=True)
    return view, bus


def new_run_id() -> str:
    return uuid.uuid4().hex[:12]


__all__ = ["Launcher", "launched_services", "live_services", "new_run_id", "check_http_port"]
