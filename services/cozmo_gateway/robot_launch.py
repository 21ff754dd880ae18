"""What a launched run with robots does besides starting processes (``runtime.launcher``).

Which gateways it starts itself (not an ``external`` robot's: that one is
started on the robot's own machine, and the world waits for its liveliness as
for any gateway), where its embedded router listens (a free loopback port
unless the robots file's ``[router] listen`` says otherwise: anything else
exposes the bus to whoever reaches it, and the run's credentials are then what
keeps others out), what it tells the person at the terminal (where to put each
physical robot, how to start an external gateway and which credentials file it
needs), and the robots' stops that keep a run from being completed: a move
refused or cut short by a stop (``pcm estop``, a latched stop, the heartbeat's
silence) is not the body being blocked, whatever the model was told.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from pcm_lib.messages import RobotOutcome

if TYPE_CHECKING:
    from ..runtime.node import RunSpec
    from ..runtime.security import RunCredentials
    from .robots_file import RobotDef

#: failed outcomes that are what the body met (the controller's); every other reason is a stop
BODY_REASONS = frozenset({"blocked", "timeout", "lifted", "no-pose"})
#: how long a run with an external gateway waits for it to join (copying its credentials, starting it)
EXTERNAL_START_S = 600.0


def launched_bodies(robots: dict[str, "RobotDef"]) -> tuple[str, ...]:
    """The bodies whose gateway the launcher starts: every robot's but an external one's."""
    return tuple(b for b, r in robots.items() if not r.external)


def start_timeout(robots: dict[str, "RobotDef"], timeout_s: float) -> float:
    """How long the services may take to come up: at least ``EXTERNAL_START_S`` with an external gateway."""
    return max(timeout_s, EXTERNAL_START_S) if any(r.external for r in robots.values()) else timeout_s


def router_endpoints(robots_file: str | None, free_port: Callable[[], int]) -> tuple[str, str]:
    """(where the embedded router listens, where this machine's processes connect to it)."""
    from .robots_file import router_listen

    listen = router_listen(robots_file) or f"tcp/127.0.0.1:{free_port()}"
    host, _, port = listen.removeprefix("tcp/").rpartition(":")
    local = "127.0.0.1" if host in ("0.0.0.0", "[::]", "localhost") else host
    return listen, f"tcp/{local}:{port}"


def announce_robots(spec: "RunSpec", robots: dict[str, "RobotDef"], agents: list[str], initial, endpoint: str,
                    creds: "RunCredentials | None") -> None:
    """Print where to put each physical robot and, for an external gateway, how to start it."""
    from ..runtime.security import service_user
    from .placement import placement_line

    for body, r in robots.items():
        if not r.fake:
            print(f"# {placement_line(body, initial[agents.index(body)], r.name)}", flush=True)
        if not r.external:
            continue
        cred = creds.file(service_user("gateway", body)) if creds is not None else None
        print(f"# {body}'s gateway is external: on its machine, beside a copy of {spec.robots} (as robots.toml)"
              + (f" and of {cred} (mode 0600)" if cred else "") + ", run\n"
              f"#   pcm run {spec.scenario} --condition {spec.condition} --seed {spec.seed} --run-id {spec.run_id} "
              f"--service gateway --agent {body} --robots robots.toml --connect {reachable(spec.robots, endpoint)}"
              + (f" --credentials {cred.name}" if cred else "") + "\n#   the run waits for it", flush=True)


def reachable(robots_file: str | None, endpoint: str) -> str:
    """The router's endpoint as another machine connects to it: a router on every interface is
    reached at this machine's address, which the person fills in."""
    from .robots_file import router_listen

    listen = router_listen(robots_file) or ""
    if listen.startswith(("tcp/0.0.0.0:", "tcp/[::]:")):
        return f"tcp/THIS_MACHINES_ADDRESS:{endpoint.rpartition(':')[2]}"
    return endpoint


def robot_stops(recording: Path) -> dict[int, dict[str, str]]:
    """Per tick, the bodies whose move a stop refused or cut short, and the stop's reason, from the
    recorded ``RobotOutcome`` messages (none when there is no recording)."""
    from ..runtime.recorder import read_messages

    stops: dict[int, dict[str, str]] = {}
    try:
        for _, schema, _, payload in read_messages(recording):
            if schema != RobotOutcome.SCHEMA:
                continue
            out = json.loads(payload)
            if out.get("status") == "failed" and out.get("reason") not in BODY_REASONS:
                stops.setdefault(int(out["tick"]), {})[str(out["body"])] = str(out.get("reason") or "stop")
    except FileNotFoundError:
        return {}
    return dict(sorted(stops.items()))


def with_robot_stops(incidents: list[dict], stops: dict[int, dict[str, str]]) -> list[dict]:
    """``incidents`` (``summary.tick_incidents``) with each tick's stopped robots (``robots_stopped``: body ->
    the stop's reason) in that tick's incident, a new one for a tick that had none."""
    by_tick = {i["tick"]: dict(i) for i in incidents}
    for t, bodies in stops.items():
        by_tick.setdefault(t, {"tick": t, "no_decision": {}, "unrecorded": [], "timed_out_humans": [],
                               "waited_in_vain": [], "down": {}})["robots_stopped"] = bodies
    return [by_tick[t] for t in sorted(by_tick)]


def stops_line(stops: dict[int, dict[str, str]]) -> str:
    """Why a run with robots' stops is not completed, in one line ('' when there were none)."""
    if not stops:
        return ""
    bodies = sorted({b for s in stops.values() for b in s})
    reasons = sorted({why for s in stops.values() for why in s.values()})
    return (f"{len(stops)} ticks with a robot's move stopped ({', '.join(bodies)}: {', '.join(reasons)}; "
            f"first {min(stops)}): the model was told its body was blocked")
