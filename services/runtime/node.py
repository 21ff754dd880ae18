"""One service in one process: ``pcm run --service KIND ...``, and ``serve``, which every process runs.

Every process rebuilds the run's setup from the scenario, the condition and
the seed (the initial layout is part of the experiment's design, known to
every participant as its prior), and the run's deployment (who plays which
agent, which body is a robot: ``deployment``), then joins the bus and plays its part.

``serve(service)`` is the one lifecycle of a service process (base.Service):
it awaits ``service.run()`` and returns its exit code; SIGTERM or SIGINT
cancels it (exit ``STOPPED``, 143, unless the service's stop is its normal end,
as the recorder's is), and ends the process within ``STOP_GRACE_S`` even when
a clean stop hangs; ``service.close()`` runs in every case.  A process started
by the launcher dies with it (``procs.spawn``).
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pcm_lib.scenario import ScenarioDef, ScenarioError, Setup, build, draw_layout
from pcm_lib.trajectory import layout_rng

from ..agent.human import HumanService
from ..agent.service import AgentService
from .base import STOPPED, Service
from .bus import Bus, ZenohBus, zenoh_config
from .deployment import Deployment, load_deployed
from ..tools.foxglove import foxglove_tap
from ..perception.service import PerceptionService
from .recorder import RecorderService
from ..world.service import WorldService

if TYPE_CHECKING:
    from ..cozmo_gateway.robots_file import RobotDef

SERVICES = ("world", "perception", "agent", "human", "recorder", "gateway")
STOP_GRACE_S = 3.0  # a stopped service that has not finished by then exits anyway (the launcher kills at 5 s)


@dataclass(frozen=True)
class RunSpec:
    """What identifies a run, shared by the launcher and every service."""

    scenario: str
    condition: str
    seed: int
    run_id: str
    out: Path
    clock: str = "lockstep"
    planner: str = "fast"
    deadline_s: float = 10.0
    period_s: float = 0.5
    params: tuple[tuple[str, object], ...] = ()  # ModelParams overrides, e.g. (("turn_deg", 45),)
    humans: tuple[str, ...] = ()  # agents played by a person, besides the scenario file's kind = "human"
    http_port: int = 0  # a human's page (0: any free port)
    robots: str | None = None  # robots.toml: the physical bodies and how to reach them


def check_run_id(run_id: str) -> str:
    """A run id as given on the command line: a plain key-expression chunk, else a ScenarioError naming it."""
    from pcm_lib import topics

    try:
        return topics.check_id(run_id)
    except ValueError:
        raise ScenarioError(f"--run-id {run_id!r}: use 1-64 ASCII letters, digits, '_' or '-' "
                            "(no wildcard, '/', '?', '#', '$' or space)") from None


class Resolved(NamedTuple):
    """What a run's spec names, rebuilt by every process: the setup, the initial poses, the deployment."""

    setup: Setup
    initial: np.ndarray
    deployment: Deployment


def resolve(spec: RunSpec, loaded: tuple[ScenarioDef, Deployment] | None = None) -> Resolved:
    """The run's setup, its initial poses and its deployment (the scenario file's and ``--human``).

    ``loaded``: the scenario's model and its deployment in ``spec.condition``
    (``load_deployed``), when the caller has read the file already.
    """
    sc, deployment = loaded if loaded is not None else load_deployed(spec.scenario, spec.condition)
    setup = build(sc, spec.condition, dict(spec.params))
    deployment = deployment.with_humans(spec.humans, setup.scene.names[: setup.scene.n_agents], sc.name)
    return Resolved(setup, draw_layout(sc, setup.scene, layout_rng(spec.seed)), deployment)


def physical_robots(spec: RunSpec, setup: Setup, deployment: Deployment) -> dict[str, "RobotDef"]:
    """The run's robots by the body they embody: the robots file's, and those the deployment names."""
    from ..cozmo_gateway.robots_file import RobotsFileError, load_robots

    named = deployment.robots
    if spec.robots is None:
        if named:
            raise ScenarioError(f"{setup.scenario}: {', '.join(named)} {'is' if len(named) == 1 else 'are'} physical "
                                  "(robot = ...): give --robots FILE")
        return {}
    try:
        robots = load_robots(spec.robots)
    except RobotsFileError as exc:
        raise ScenarioError(str(exc)) from None
    by_body = {r.body: r for r in robots.values()}
    agents = setup.scene.names[: setup.scene.n_agents]
    for body in by_body:
        if body not in agents:
            raise ScenarioError(f"{spec.robots}: body {body!r} is not an agent of {setup.scenario} ({', '.join(agents)})")
    for entity, robot in named.items():
        if robot not in robots:
            raise ScenarioError(f"{setup.scenario}: {entity}.robot {robot!r} is not in {spec.robots}")
        if robots[robot].body != entity:
            raise ScenarioError(f"{spec.robots}: robots.{robot}.body is {robots[robot].body!r}, the scenario says {entity!r}")
    return by_body


def parse_params(items: list[str] | None) -> tuple[tuple[str, object], ...]:
    """``KEY=VALUE`` pairs (VALUE read as JSON when it parses, else as a string).

    A number must be finite: ``NaN``, ``Infinity`` (JSON's extensions) and
    strings such as ``inf`` or ``nan`` that a float field would take are refused.
    """
    import json
    import math

    def finite(x: object) -> bool:
        if isinstance(x, float):
            return math.isfinite(x)
        if isinstance(x, str):
            try:
                return math.isfinite(float(x))
            except ValueError:
                return True  # not a number at all: the field's own validation decides
        if isinstance(x, list):
            return all(finite(v) for v in x)
        if isinstance(x, dict):
            return all(finite(v) for v in x.values())
        return True

    out = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--param {item!r}: expected KEY=VALUE")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        if not finite(parsed):
            raise ValueError(f"--param {key}: {value!r} is not a finite number")
        out.append((key, parsed))
    return tuple(out)


def checkpoint_path(spec: RunSpec, service: str) -> Path:
    """Where a service of the run keeps the state it resumes from after a restart."""
    path = spec.out / "checkpoints" / f"{service}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def gateway_robot(robots: dict[str, "RobotDef"], body: str | None) -> "RobotDef":
    """The robot of ``body`` (``--agent`` of ``--service gateway``) among the run's ``robots``
    (``physical_robots``), else a ScenarioError naming the bodies."""
    if body not in robots:
        raise ScenarioError(f"--service gateway needs --agent BODY, one of the robots' bodies: "
                            f"{', '.join(robots) or 'none'}")
    return robots[body]


def make_service(kind: str, bus: Bus, spec: RunSpec, agent: str | None = None,
                 robot_address: str | None = None, resolved: Resolved | None = None,
                 robots: dict[str, "RobotDef"] | None = None) -> Service:
    """The service ``kind`` of the run ``spec`` on ``bus`` (``robot_address``: a gateway's robot, HOST:PORT
    instead of the robots file's).  ``resolved`` and ``robots`` (``physical_robots``): the spec's, when
    the caller has them already; else read here."""
    setup, initial, deployment = resolved if resolved is not None else resolve(spec)
    if kind in ("world", "gateway") and robots is None:
        robots = physical_robots(spec, setup, deployment)
    if kind == "world":
        return WorldService(bus, spec.run_id, setup, initial, spec.clock, spec.deadline_s, spec.period_s,
                            physical=tuple(b for b in setup.scene.names if b in robots),
                            services=("perception", "recorder"))
    if kind == "perception":
        return PerceptionService(bus, spec.run_id, setup, checkpoint_path(spec, "perception"))
    if kind == "agent":
        if agent is None:
            raise ValueError("--service agent needs --agent ID")
        return AgentService(bus, spec.run_id, setup, agent, initial, spec.seed, checkpoint_path(spec, agent),
                            planner=spec.planner)
    if kind == "human":
        if agent is None:
            raise ValueError("--service human needs --agent ID")
        return HumanService(bus, spec.run_id, setup, agent, initial, spec.clock, spec.deadline_s, out=spec.out,
                            http_port=spec.http_port)
    if kind == "recorder":
        spec.out.mkdir(parents=True, exist_ok=True)
        recorder = RecorderService(bus, spec.run_id, spec.out / "run.mcap")
        recorder.log_file.derived = foxglove_tap(setup)
        return recorder
    if kind == "gateway":
        from ..cozmo_gateway.main import gateway_service  # pycozmo: the 'cozmo' extra

        robot = gateway_robot(robots, agent)
        return gateway_service(bus, spec.run_id, robot, robot_address or robot.address)
    raise ValueError(f"unknown service {kind!r}; services: {', '.join(SERVICES)}")


async def serve(service: Service) -> int:
    """Run ``service`` until it finishes or SIGTERM / SIGINT stops it; the process's exit code.

    A stop cancels ``service.run()``: its exit code if it returns one (a
    recorder's stop is its normal end), else ``STOPPED``.  Whatever happens
    the process ends within ``STOP_GRACE_S`` of the stop, and
    ``service.close()`` runs before ``serve`` returns or raises.
    """
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(service.run())

    def stop() -> None:
        task.cancel()
        hard = threading.Timer(STOP_GRACE_S, os._exit, (STOPPED,))
        hard.daemon = True
        hard.start()

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop)
    try:
        return await task
    except asyncio.CancelledError:
        logging.getLogger("pcm").info("%s stopped", service.name)
        return STOPPED
    finally:
        service.close()  # the handlers stay until the loop closes: a later signal only re-arms the hard exit


async def serve_on(kind: str, spec: RunSpec, connect: str, agent: str | None = None, user: str | None = None,
                   password: str | None = None, robot_address: str | None = None, resolved: Resolved | None = None,
                   robots: dict[str, "RobotDef"] | None = None) -> int:
    """The service ``kind`` of the run, in this process, on the Zenoh router at ``connect``: its exit code
    (``resolved``, ``robots``: as ``make_service`` takes them)."""
    with ZenohBus(zenoh_config(connect=connect, user=user, password=password)) as bus:
        return await serve(make_service(kind, bus, spec, agent, robot_address, resolved, robots))
