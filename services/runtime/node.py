"""One service in one process: ``pcm run --service KIND ...``.

Every process rebuilds the run's setup from the scenario, the condition and
the seed (the initial layout is part of the experiment's design, known to
every participant as its prior), then joins the bus and plays its part.

A process started by the launcher dies with it: ``parent_death_hook`` (run in
the child between fork and exec) asks Linux for a signal when the launcher's
thread that started it ends.  ``serve`` makes a SIGTERM end the process within
``STOP_GRACE_S`` even when a clean stop hangs.
"""

from __future__ import annotations

import asyncio
import ctypes
import logging
import os
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pcm_lib.scenario import ScenarioError, Setup, build, draw_layout, load_scenario
from pcm_lib.trajectory import layout_rng

from ..agent.human import HumanService
from ..agent.service import AgentService
from .bus import Bus, ZenohBus, zenoh_config
from ..tools.foxglove import foxglove_tap
from ..perception.service import PerceptionService
from .recorder import RecorderService
from ..world.service import WorldService

if TYPE_CHECKING:
    from ..cozmo_gateway.robots_file import RobotDef

SERVICES = ("world", "perception", "agent", "human", "recorder", "gateway")
STOP_GRACE_S = 1.0  # a stopped service that has not finished by then exits anyway
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def parent_death_hook(signum: int = signal.SIGKILL):
    """A ``preexec_fn`` making the child receive ``signum`` when the thread that forked it ends.

    Linux ties the parent-death signal to the forking thread, so the launcher
    starts its children from its event loop's (main) thread.  If the parent is
    already gone when the child runs the hook, the child exits at once.  Off
    Linux the hook does nothing.
    """
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the forked child
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def hook() -> None:
        prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return hook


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
    humans: tuple[str, ...] = ()  # agents played by a person, besides the scenario's kind = "human"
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


def resolve(spec: RunSpec) -> tuple[Setup, np.ndarray]:
    sc = load_scenario(spec.scenario)
    setup = build(sc, spec.condition, dict(spec.params))
    agents = setup.scene.names[: setup.scene.n_agents]
    for h in spec.humans:
        if h not in agents:
            raise ScenarioError(f"--human {h!r}: not an agent of {sc.name} ({', '.join(agents)})")
    if spec.humans:
        setup = setup.model_copy(update={"humans": tuple(sorted(set(setup.humans) | set(spec.humans)))})
    return setup, draw_layout(sc, setup.scene, layout_rng(spec.seed))


def physical_robots(spec: RunSpec, setup: Setup) -> dict[str, "RobotDef"]:
    """The run's robots by the body they embody: the robots file's, and those the scenario names."""
    from ..cozmo_gateway.robots_file import RobotsFileError, load_robots

    named = dict(setup.robots)
    if spec.robots is None:
        if named:
            raise ScenarioError(f"{setup.scenario}: {', '.join(named)} are physical (robot = ...): give --robots FILE")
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


def make_service(kind: str, bus: Bus, spec: RunSpec, agent: str | None = None):
    setup, initial = resolve(spec)
    if kind == "world":
        return WorldService(bus, spec.run_id, setup, initial, spec.clock, spec.deadline_s, spec.period_s,
                            physical=tuple(b for b in setup.scene.names if b in physical_robots(spec, setup)),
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
        return HumanService(bus, spec.run_id, setup, agent, initial, spec.clock, spec.deadline_s, out=spec.out)
    if kind == "recorder":
        spec.out.mkdir(parents=True, exist_ok=True)
        recorder = RecorderService(bus, spec.run_id, spec.out / "run.mcap")
        recorder.log_file.derived = foxglove_tap(setup)
        return recorder
    raise ValueError(f"unknown service {kind!r}; services: {', '.join(SERVICES)}")


async def serve(kind: str, spec: RunSpec, connect: str, agent: str | None = None,
                user: str | None = None, password: str | None = None) -> int:
    """Run one service against a Zenoh router until it finishes or is told to stop."""
    loop = asyncio.get_running_loop()
    bus = ZenohBus(zenoh_config(connect=connect, user=user, password=password), loop)
    try:
        service = make_service(kind, bus, spec, agent)
        task = asyncio.ensure_future(service.run(spec.http_port) if kind == "human" else service.run())

        def stop() -> None:
            if isinstance(service, RecorderService):
                service.stop.set()
            else:
                task.cancel()
            hard = threading.Timer(STOP_GRACE_S, os._exit, (143,))
            hard.daemon = True
            hard.start()

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop)
        try:
            await task
        except asyncio.CancelledError:
            logging.getLogger("pcm").info("%s stopped", kind)
            return 143
        return getattr(service, "exit_code", 0)
    finally:
        if kind == "recorder" and "service" in locals():
            service.log_file.close()
        bus.close()
