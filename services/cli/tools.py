"""``pcm view``, ``pcm inspect``, ``pcm explain`` and ``pcm replay``: a spectator's page of a run, a recording's
per-tick table, one decision explained, and a recorded run re-enacted by robots (services/ui, services/tools)."""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from pcm_lib.scenario import ScenarioError

from ..runtime.bus import BusError, connection_args
from ..runtime.security import CredentialsError, client_credentials
from ..runtime.summary import read_summary
from .common import NATURAL, PORT, SECONDS, extra_present, number
from .run import run_spec


def _replay_setup_named(args: argparse.Namespace, recorded, rec: Path):
    """The setup a user named for a replay: the recording's condition and seed where they gave none; a
    scenario or condition that contradicts the recording's summary.json is refused."""
    from ..ui.view import ViewError

    if recorded is not None:
        args.condition = args.condition or recorded.condition
        if args.seed is None:
            args.seed = read_summary(rec.parent).get("seed", 0)  # there: replay_setup read the recording's
    args.seed = 0 if args.seed is None else args.seed
    setup = run_spec(args, "replay")[1].setup
    if recorded is not None and (setup.scenario, setup.condition) != (recorded.scenario, recorded.condition):
        raise ViewError(f"{rec} records {recorded.scenario} / {recorded.condition}, not {setup.scenario} / "
                        f"{setup.condition}; leave the scenario out to view the recording's own")
    return setup


def cmd_view(args: argparse.Namespace) -> int:
    from ..ui.view import ViewError, ViewService, live_bus, recorded_humans, recording_path, replay_setup

    async def go() -> None:
        if args.replay:
            rec = recording_path(args.replay)
            setup = replay_setup(rec)
            if args.scenario:
                setup = _replay_setup_named(args, setup, rec)
            await ViewService(None, "replay", setup, rec, humans=recorded_humans(rec)).run(args.http_port)
            return
        if not args.connect:
            raise ViewError("a live view needs --connect ENDPOINT (or --replay FILE)")
        args.seed = 0 if args.seed is None else args.seed
        setup, _, deployment = run_spec(args, args.run_id or "*")[1] if args.scenario else (None, None, None)
        humans = deployment.humans if deployment is not None else ()
        client = client_credentials(args.user, args.credentials, "view")
        with live_bus(args.connect, client["user"], client["password"], asyncio.get_running_loop()) as bus:
            await ViewService(bus, args.run_id or "*", setup, humans=humans).run(args.http_port)

    try:
        asyncio.run(go())
    except KeyboardInterrupt:
        return 130
    except (ViewError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the page's port
        from ..agent.person_page import http_port_error

        print(f"error: {http_port_error(args.http_port, exc)}", file=sys.stderr)
        return 2
    except (CredentialsError, BusError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from ..tools.inspection import RecordingError, inspect_table

    try:
        print(inspect_table(Path(args.recording)))
    except FileNotFoundError:
        print(f"error: {args.recording}: no such file", file=sys.stderr)
        return 2
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_explain(args: argparse.Namespace) -> int:
    from ..tools.explain import main

    return main(args.recording, args.agent, args.tick)


def cmd_replay(args: argparse.Namespace) -> int:
    if not extra_present("cozmo", "pcm replay"):  # its robots are driven through pycozmo, fake ones too
        return 2
    from ..tools.replay import main

    return main(args)


def add_view(sub: argparse._SubParsersAction) -> None:
    """``pcm view``."""
    v = sub.add_parser("view", help="a spectator's page of a run, live or replayed")
    v.add_argument("scenario", nargs="?", help="the run's scenario: bodies, preferences, scripted events (a replay "
                                               "with summary.json beside it needs none)")
    connection_args(v, connect_help="the run's Zenoh router")
    v.add_argument("--run-id", help="the run to watch (default: any)")
    v.add_argument("--replay", help="a run.mcap, or the run's directory, to play back")
    v.add_argument("--condition", help="the run's condition, with a scenario (default: the recording's, else the "
                                       "scenario's first)")
    v.add_argument("--seed", type=NATURAL, default=None, help="the run's seed, with a scenario (default: the "
                                                               "recording's, else 0)")
    v.add_argument("--http-port", type=PORT, default=0, help="the page's loopback port (0: any free port)")
    v.set_defaults(func=cmd_view, out=None, clock="lockstep", planner="fast", deadline=10.0, period=0.5,
                   param=None, human=None)


def add_replay(sub: argparse._SubParsersAction) -> None:
    """``pcm replay``."""
    rep = sub.add_parser("replay", help="drive robots through a recorded run (the paper's offline mode)")
    rep.add_argument("recording", help="DIR/run.mcap")
    rep.add_argument("--robots", required=True, help="robots.toml: which bodies the robots re-enact")
    rep.add_argument("--speed", type=SECONDS, default=1.0,
                     help="speed factor on the recording's timing (2: twice as fast)")
    rep.add_argument("--pause", type=number(float, 0.0), default=0.0, help="seconds to wait after each tick")
    rep.add_argument("--step", action="store_true", help="wait for Enter before each tick")
    rep.add_argument("--from", dest="from_tick", type=NATURAL, default=0, help="first tick")
    rep.add_argument("--to", dest="to_tick", type=NATURAL, help="last tick")
    connection_args(rep, connect_help="a Zenoh router to use instead of an embedded one")
    rep.add_argument("--out", help="where replay.json goes (default: DIR/replay)")
    rep.set_defaults(func=cmd_replay)


def add_inspect(sub: argparse._SubParsersAction) -> None:
    """``pcm inspect``."""
    q = sub.add_parser("inspect", help="print a per-tick table of a recording")
    q.add_argument("recording", help="a run.mcap (its continuations run.1.mcap, ... follow) or a run directory")
    q.set_defaults(func=cmd_inspect)


def add_explain(sub: argparse._SubParsersAction) -> None:
    """``pcm explain``."""
    x = sub.add_parser("explain", help="one agent's decision at one tick of a recording, in words and numbers")
    x.add_argument("recording", help="a run.mcap (its continuations follow) or a run directory")
    x.add_argument("--agent", required=True, help="the agent whose decision is told (e.g. agent1)")
    x.add_argument("--tick", type=int, required=True, help="the tick of the decision (pcm inspect lists them)")
    x.set_defaults(func=cmd_explain)
