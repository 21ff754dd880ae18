"""Every key expression of the bus, in one place (documented in docs/bus.md).

    pcm/<run>/world/state               WorldState     world -> perception, recorders
    pcm/<run>/agent/<id>/observation    Observation    perception -> agent <id>
    pcm/<run>/agent/<id>/move           MoveMsg        agent <id> -> world
    pcm/<run>/agent/<id>/valence        ValenceMsg     agent <id> -> other agents, recorders
    pcm/<run>/agent/<id>/diagnostics    Diagnostics    agent <id> -> recorders only
    pcm/<run>/agent/<id>/mind           MindMsg        agent <id> -> recorders, spectators
    pcm/<run>/status/<service>          Status         any service -> launcher, recorders
    pcm/<run>/alive/<service>           liveliness token of each live service
    pcm/<run>/robot/<body>/command      RobotCommand   world or replay -> the body's gateway
    pcm/<run>/robot/<body>/outcome      RobotOutcome   gateway -> world or replay
    pcm/<run>/robot/<body>/pose         RobotPose      gateway -> world, recorders
    pcm/<run>/robot/heartbeat           Heartbeat      world or replay -> gateways (silence stops them)
    pcm/<run>/robot/stop                Stop           world or replay -> gateways
    pcm/estop                           Stop           `pcm estop` -> every gateway of every run

An agent publishes only under ``pcm/<run>/agent/<id>/`` and subscribes only to
its own observation and to every agent's valence: ``agent_subscriptions`` is
the whole list, and the access-control rules are derived from these functions.
"""

from __future__ import annotations

import re

_ID = re.compile(r"[A-Za-z0-9_-]{1,64}", re.ASCII)


def check_id(name: str) -> str:
    """Ids (run, agent, service) are plain key-expression chunks: 1-64 ASCII letters, digits, '_' or '-'.

    So no wildcard ('*', '$*', '**'), no '/', '?', '#', space, newline or
    non-ASCII letter can widen a key expression built from one.
    """
    if not isinstance(name, str) or not _ID.fullmatch(name):
        raise ValueError(f"invalid id {name!r}: use 1-64 ASCII letters, digits, '_' or '-'")
    return name


def root(run: str) -> str:
    """``run`` may be '*' to build patterns over every run (access control)."""
    return f"pcm/{run if run == '*' else check_id(run)}"


def agent_root(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}"


def world_state(run: str) -> str:
    return f"{root(run)}/world/state"


def observation(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}/observation"


def move(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}/move"


def valence(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}/valence"


def diagnostics(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}/diagnostics"


def mind(run: str, agent: str) -> str:
    return f"{root(run)}/agent/{check_id(agent)}/mind"


def all_minds(run: str) -> str:
    return f"{root(run)}/agent/*/mind"


def status(run: str, service: str) -> str:
    return f"{root(run)}/status/{check_id(service)}"


def alive(run: str, service: str) -> str:
    return f"{root(run)}/alive/{check_id(service)}"


def gateway(body: str) -> str:
    """The one sender the contract admits on a body's robot pose and outcomes (``gateway-<body>``),
    and the name it speaks under (status, liveliness token).

    Only the name: which bodies of a run have one is the run's deployment, not known here.
    """
    return f"gateway-{check_id(body)}"


def robot_command(run: str, body: str) -> str:
    return f"{root(run)}/robot/{check_id(body)}/command"


def robot_outcome(run: str, body: str) -> str:
    return f"{root(run)}/robot/{check_id(body)}/outcome"


def robot_pose(run: str, body: str) -> str:
    return f"{root(run)}/robot/{check_id(body)}/pose"


def robot_heartbeat(run: str) -> str:
    return f"{root(run)}/robot/heartbeat"


def robot_stop(run: str) -> str:
    return f"{root(run)}/robot/stop"


#: run-independent: an emergency stop reaches every gateway whatever run it serves
ESTOP = "pcm/estop"


def gateway_subscriptions(run: str, bodies: list[str]) -> list[str]:
    """What a gateway listens to: its bodies' commands and valences, the heartbeat, the stops."""
    return ([robot_command(run, b) for b in bodies] + [valence(run, b) for b in bodies]
            + [robot_heartbeat(run), robot_stop(run), ESTOP])


def all_moves(run: str) -> str:
    return f"{root(run)}/agent/*/move"


def all_valences(run: str) -> str:
    return f"{root(run)}/agent/*/valence"


def all_alive(run: str) -> str:
    return f"{root(run)}/alive/*"


def everything(run: str) -> str:
    return f"{root(run)}/**"


def agent_subscriptions(run: str, agent: str) -> list[str]:
    """What an agent process listens to: its own observation and every valence."""
    return [observation(run, agent), all_valences(run)]


def agent_of(key: str) -> str | None:
    """The agent id in an ``.../agent/<id>/...`` key, else None."""
    parts = key.split("/")
    if len(parts) >= 4 and parts[0] == "pcm" and parts[2] == "agent":
        return parts[3]
    return None


def kind_of(key: str) -> str | None:
    """The topic a concrete key belongs to, run and ids left out: ``agent/move``, ``world/state``,
    ``status``, ``robot/pose``, ``robot/heartbeat``, ``estop`` ...; None for a key outside the bus."""
    if key == ESTOP:
        return "estop"
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "pcm":
        return None
    rest = parts[2:]
    if rest == ["world", "state"]:
        return "world/state"
    if len(rest) == 3 and rest[0] == "agent" and rest[2] in ("observation", "move", "valence", "diagnostics", "mind"):
        return f"agent/{rest[2]}"
    if len(rest) == 2 and rest[0] in ("status", "alive"):
        return rest[0]
    if len(rest) == 3 and rest[0] == "robot" and rest[2] in ("command", "outcome", "pose"):
        return f"robot/{rest[2]}"
    if rest in (["robot", "heartbeat"], ["robot", "stop"]):
        return "/".join(rest)
    return None


def senders_of(key: str) -> tuple[str, ...]:
    """Who alone may publish on ``key``: the one fact that the router's access control enforces
    (``services.runtime.security``) and every consumer checks against a message's ``sender``.

    An agent's keys are the agent's; a service's status is the service's; the world state and the
    robots' commands, heartbeat and stop are the world's (or ``pcm replay``'s, which drives robots
    from a recording on a router of its own); observations are perception's; a body's pose and
    outcomes are its gateway's; the emergency stop is ``estop``'s.  Empty for a key outside the bus.
    """
    kind = kind_of(key)
    parts = key.split("/")
    if kind is None:
        return ()
    if kind == "estop":
        return ("estop",)
    if kind == "world/state":
        return ("world",)
    if kind == "agent/observation":
        return ("perception",)
    if kind.startswith("agent/"):
        return (parts[3],)
    if kind in ("status", "alive"):
        return (parts[3],)
    if kind in ("robot/pose", "robot/outcome"):
        return (gateway(parts[3]),)
    return ("world", "replay")  # robot commands, heartbeat, stop
