"""``pcm run``, ``pcm human`` and ``pcm estop``: a run of a scenario, a person in an agent's place on a
running bus, the emergency stop of every robot on a router; and the run spec built from a command's options."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
import time
from pathlib import Path

from pcm_lib.scenario import ScenarioError
from pcm_lib.simulation import run as run_direct

from ..agent.person_page import HttpPortError
from ..runtime.bus import BusError, connection_args
from ..runtime.deployment import Deployment, check_transport, load_deployed
from ..runtime.node import (SERVICES, Resolved, RunSpec, check_run_id, gateway_robot, physical_robots, resolve,
                            serve_on)
from ..runtime.security import CredentialsError, client_credentials, service_user
from .common import (NATURAL, PORT, SECONDS, check_fresh, check_out, model_params, refusal, remove_new,
                     require_extra)


def run_spec(args: argparse.Namespace, run_id: str) -> tuple[RunSpec, Resolved]:
    """The RunSpec named by a command's options (scenario, condition, seed, out, clock, ...) and what it
    resolves to (``node.resolve``), the scenario file read once."""
    loaded = load_deployed(args.scenario, args.condition)  # no condition: the first's deployment
    sc = loaded[0]
    condition = args.condition or next(iter(sc.conditions))
    if condition not in sc.conditions:
        raise ScenarioError(f"{sc.name}: unknown condition {condition!r}; conditions: {', '.join(sc.conditions)}")
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{condition}-s{args.seed}-{run_id}"
    spec = RunSpec(str(args.scenario), condition, args.seed, run_id, out, args.clock, args.planner, args.deadline,
                   args.period, model_params(args.param), tuple(args.human or ()), args.http_port,
                   getattr(args, "robots", None))
    return spec, resolve(spec, loaded)


def _check_pages(args: argparse.Namespace, deployment: Deployment) -> None:
    """A whole run's pages: --view-port needs the launched run; a busy port is refused before anything starts."""
    from ..runtime.launcher import check_http_port

    view_port = getattr(args, "view_port", None)
    if view_port is not None and args.transport != "zenoh":
        raise ValueError(f"--view-port serves the live view of a launched run; it needs --transport zenoh, "
                         f"not {args.transport}")
    if len(deployment.humans) == 1 and args.transport == "zenoh":
        check_http_port(args.http_port)
    if view_port:
        check_http_port(view_port, "--view-port")


def _whole_run(args: argparse.Namespace, spec: RunSpec, resolved: Resolved):
    """A whole run's checks before anything starts (its pages, its transport, its robots file: a
    ScenarioError or ValueError), the notices for people played by their minds printed; the
    Launcher of a zenoh run (None for the other transports)."""
    from ..runtime.launcher import Launcher

    _check_pages(args, resolved.deployment)
    for line in check_transport(resolved.deployment, spec.robots, args.transport):
        print(line, file=sys.stderr)
    if args.transport != "zenoh":
        return None
    return Launcher(spec, args.connect, user=args.user, credentials=args.credentials,
                    view_port=getattr(args, "view_port", None), resolved=resolved)


def cmd_run(args: argparse.Namespace) -> int:
    from ..runtime.launcher import new_run_id

    logging.basicConfig(level=os.environ.get("PCM_LOG_LEVEL", "WARNING"), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    created = None
    try:
        launches_robots = getattr(args, "robots", None) and args.service is None and args.transport == "zenoh"
        if launches_robots or args.service == "gateway":  # a gateway drives its robot, fake or real, with pycozmo
            require_extra("cozmo", "--robots" if args.service is None else "--service gateway")
        spec, resolved = run_spec(args, check_run_id(args.run_id) if args.run_id is not None else new_run_id())
        setup, initial, deployment = resolved
        launcher = _whole_run(args, spec, resolved) if args.service is None else None
        if args.service is None:  # a whole run: its --out holds this run alone
            check_fresh(spec.out, args.overwrite)
        if args.service in (None, "recorder"):  # a whole run, or the process that writes the recording
            created = check_out(spec.out)
        robots = physical_robots(spec, setup, deployment) if args.service in ("world", "gateway") else None
        if args.service == "gateway":
            gateway_robot(robots, args.agent)
        if args.service:
            own = (service_user(args.service, args.agent) if args.agent or args.service not in ("agent", "human", "gateway")
                   else None)
            client = client_credentials(args.user, args.credentials, own)
    except (ValueError, HttpPortError) as exc:  # ScenarioError, a bad --param, an unwritable --out, a busy port
        print(refusal(exc), file=sys.stderr)
        return 2
    if args.service:
        if not args.connect:
            print("error: --service needs --connect ENDPOINT (the router to join)", file=sys.stderr)
            return 2
        try:
            return asyncio.run(serve_on(args.service, spec, args.connect, args.agent, client["user"],
                                        client["password"], getattr(args, "robot_address", None), resolved, robots))
        except HttpPortError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except BusError as exc:
            print(f"error: {args.service}: {exc} at {args.connect} as user {client['user'] or '(none)'}",
                  file=sys.stderr)
            return 2
    print(f"# {setup.scenario} / {spec.condition}, seed {spec.seed}, {setup.iterations} iterations, "
          f"transport {args.transport}, run {spec.run_id}, out {spec.out}", flush=True)
    start = time.perf_counter()
    try:
        rc = _whole_run_rc(args, spec, resolved, launcher)
    finally:
        remove_new(spec.out, created)  # a run that wrote nothing (a router that cannot be joined) leaves no folder
    if rc is None:
        return 2
    written = [n for n in ("run.mcap", "summary.json", "trajectory.json") if (spec.out / n).exists()]
    print(f"# finished in {time.perf_counter() - start:.2f} s with exit code {rc}; "
          f"{', '.join(written) or 'nothing'} in {spec.out}", flush=True)
    return rc


def _whole_run_rc(args: argparse.Namespace, spec: RunSpec, resolved: Resolved, launcher) -> int | None:
    """A whole run on its transport: its exit code; None when the router or a page's port refused it (the
    error said in one line)."""
    from ..runtime.inproc import run_inproc
    if args.transport == "direct":
        return _run_direct(resolved.setup, resolved.initial, spec)
    if args.transport == "inproc":
        return asyncio.run(run_inproc(spec, resolved=resolved))[0]
    try:
        return asyncio.run(launcher.run())
    except HttpPortError as exc:
        print(f"error: {exc}", file=sys.stderr)
    except (BusError, CredentialsError) as exc:
        print(f"error: {exc} at {args.connect or 'the embedded router'}", file=sys.stderr)
    return None


def cmd_estop(args: argparse.Namespace) -> int:
    from ..cozmo_gateway.main import estop

    try:
        client = client_credentials(args.user, args.credentials, "estop")
        estop(args.connect, args.reason, args.release, client["user"], client["password"])
    except (CredentialsError, BusError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"# {'released the emergency stop' if args.release else 'emergency stop sent'} on {args.connect}")
    return 0


def _run_direct(setup, initial, spec: RunSpec) -> int:
    """The pure pcm_lib loop (no services, no bus): the oracle of the other transports."""
    from pcm_lib.trajectory import Trajectory

    from ..runtime.summary import run_summary, tick_incidents, write_outputs
    from ..runtime.tick_table import TickTable

    started = time.time()
    table = TickTable(list(setup.scene.names[: setup.scene.n_agents]),
                      trajectory=Trajectory(setup, spec.seed, initial))
    run_direct(setup, initial, spec.seed, spec.planner, on_tick=table.add)
    traj = table.trajectory
    summary = run_summary(spec, "direct", setup.iterations, len(traj), len(traj) == setup.iterations,
                          tick_incidents(traj, setup.iterations), started, recorded=False)
    spec.out.mkdir(parents=True, exist_ok=True)
    return 0 if write_outputs(spec.out, summary, table.rows) else 1


def cmd_human(args: argparse.Namespace) -> int:
    args.service, args.transport, args.out, args.planner, args.period = "human", "zenoh", None, "fast", 0.5
    args.param, args.human = None, [args.agent]
    return cmd_run(args)


def add_run(sub: argparse._SubParsersAction) -> None:
    """``pcm run``."""
    p = sub.add_parser("run", help="run a scenario (every service, or one with --service)")
    p.add_argument("scenario", help="situation1..situation4, crowd, or a scenario TOML file")
    p.add_argument("--condition", help="condition name (default: the scenario's first)")
    p.add_argument("--seed", type=NATURAL, default=0, help="fixes every random choice of the run")
    p.add_argument("--out", help="directory for run.mcap, summary.json, trajectory.json "
                                 "(default: runs/<scenario>-<condition>-s<seed>-<run id>)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the former run an --out holds (its run.mcap, summary.json, trajectory.json); "
                        "without it such an --out is refused")
    connection_args(p, connect_help="join this Zenoh router (e.g. tcp/10.0.0.5:7447) instead of an embedded one")
    p.add_argument("--transport", choices=["zenoh", "inproc", "direct"], default="zenoh",
                   help="zenoh: a process per service; inproc: the same services in one process; "
                        "direct: the pure pcm_lib loop")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep: each tick waits for every agent; realtime: a tick every --period s")
    p.add_argument("--deadline", type=SECONDS, default=10.0, help="lockstep: seconds to wait for the agents' moves")
    p.add_argument("--period", type=SECONDS, default=0.5, help="realtime: seconds per tick")
    p.add_argument("--planner", choices=["fast", "reference"], default="fast",
                   help="fast: the vectorised planner; reference: its node-by-node oracle (same moves)")
    p.add_argument("--service", choices=SERVICES, help="run only this service (with --connect)")
    p.add_argument("--agent", help="the agent id, with --service agent, human or gateway")
    p.add_argument("--run-id", help="run id shared by every service of a run (default: a new one)")
    p.add_argument("--param", action="append", metavar="KEY=VALUE",
                   help="override a model parameter, a ModelParams field (repeatable)")
    p.add_argument("--human", action="append", metavar="AGENT", help="a person plays this agent (repeatable)")
    p.add_argument("--http-port", type=PORT, default=0, help="loopback port of a human's page (0: any free port)")
    p.add_argument("--view-port", type=PORT, help="serve the live view of this run on this loopback port (0: any)")
    p.add_argument("--robots", help="robots.toml: bodies played by (physical or simulated) Cozmo robots "
                                    "(the cozmo extra)")
    p.add_argument("--robot-address", help="with --service gateway: the robot's HOST:PORT instead of the file's")
    p.set_defaults(func=cmd_run)


def add_estop(sub: argparse._SubParsersAction) -> None:
    """``pcm estop``."""
    es = sub.add_parser("estop", help="stop every robot on a router now (latched until --release)")
    connection_args(es, required=True, connect_help="the Zenoh router the gateways are on")
    es.add_argument("--reason", default="pcm estop", help="the reason the gateways log and report")
    es.add_argument("--release", action="store_true", help="lift the emergency stop")
    es.set_defaults(func=cmd_estop)


def add_human(sub: argparse._SubParsersAction) -> None:
    """``pcm human``."""
    h = sub.add_parser("human", help="take an agent's place on a running bus, from a web page")
    h.add_argument("scenario", help="the run's scenario: situation1..situation4, crowd, or a scenario TOML file")
    h.add_argument("--agent", required=True, help="the agent to play")
    connection_args(h, required=True, connect_help="the run's Zenoh router")
    h.add_argument("--run-id", required=True, help="the run to join (its launcher prints it)")
    h.add_argument("--condition", help="the run's condition (default: the scenario's first)")
    h.add_argument("--seed", type=NATURAL, default=0, help="the run's seed")
    h.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep", help="the run's clock")
    h.add_argument("--deadline", type=SECONDS, default=10.0,
                   help="lockstep: seconds the run waits for a move (the page's countdown)")
    h.add_argument("--http-port", type=PORT, default=0, help="loopback port of the page (0: any free port)")
    h.set_defaults(func=cmd_human)
