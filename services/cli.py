"""The ``pcm`` command and its subcommands.

- ``run``: a run of a scenario, every service in its own process over Zenoh
  (or ``--transport inproc`` / ``direct``), or one service alone (``--service``);
- ``human``: a person in an agent's place on a running bus, from a web page;
- ``view``: a spectator's page of a run, live or from a recording;
- ``inspect``: a per-tick table of a recording;
- ``experiment``, ``reproduce``, ``report``: trials over conditions, the
  paper's four situations, statistics and figures (services/science);
- ``sweep``: designs over model parameters on Dask (services/science/sweep.py);
- ``estop``, ``calibrate``, ``markers``, ``replay``: physical robots (docs/robots.md).

Every command that joins a router takes the same connection options
(``bus.connection_args``).  Bad input is refused before any work, with one
line ``error: ...`` naming the argument or field, and exit code 2.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import logging
import sys
import time
from pathlib import Path


from pcm_lib.scenario import ScenarioError, load_scenario
from pcm_lib.simulation import run as run_direct

from .agent.human import HttpPortError
from .runtime.bus import BusError, connection_args
from .runtime.node import SERVICES, RunSpec, check_run_id, gateway_robot, parse_params, resolve, serve_on
from .runtime.security import CredentialsError, client_credentials, service_user


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: ``error: ...``, exit 2."""

    def error(self, message: str):
        self.exit(2, f"error: {self.prog}: {message}\n")


def _number(kind: type, low: float, strict: bool = False, high: float | None = None):
    """An argparse type: a finite ``kind`` >= low (> low if ``strict``), <= high."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}") from None
        if not math.isfinite(value) or value < low or (strict and value == low) or (high is not None and value > high):
            bound = f"> {low}" if strict else f">= {low}"
            raise argparse.ArgumentTypeError(
                f"{text!r} must be a finite number {bound}" + (f" and <= {high}" if high is not None else ""))
        return value

    parse.__name__ = kind.__name__
    return parse


NATURAL = _number(int, 0)  # a seed, a tick
COUNT = _number(int, 1)
PORT = _number(int, 0, high=65535)
SECONDS = _number(float, 0.0, strict=True)
PROBE_BYTES = 64 * 1024  # room an output directory needs to be worth starting a run in


class OutputError(ValueError):
    """An output directory that cannot be written (one line, naming it)."""


def check_out(out: Path) -> None:
    """Create ``out`` and write, fsync and remove a probe file of PROBE_BYTES; OutputError if any step fails.

    A directory this check created is removed again when it fails.
    """
    out = Path(out)
    first_new = None
    for p in [out, *out.parents]:
        if p.exists():
            break
        first_new = p
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    probe = out / f".pcm-probe-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        with open(probe, "wb") as f:
            f.write(b"\0" * PROBE_BYTES)
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as exc:
        why = "a parent is not a directory" if isinstance(exc, (NotADirectoryError, FileExistsError)) else (
            exc.strerror or str(exc))
        try:
            probe.unlink(missing_ok=True)
            if first_new is not None:
                for p in [out, *out.parents]:
                    p.rmdir()
                    if p == first_new:
                        break
        except OSError:
            pass
        raise OutputError(f"--out {out}: cannot write there: {why}") from None


def _spec(args: argparse.Namespace, run_id: str) -> RunSpec:
    sc = load_scenario(args.scenario)
    condition = args.condition or next(iter(sc.conditions))
    if condition not in sc.conditions:
        raise ScenarioError(f"{sc.name}: unknown condition {condition!r}; conditions: {', '.join(sc.conditions)}")
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{condition}-s{args.seed}-{run_id}"
    return RunSpec(str(args.scenario), condition, args.seed, run_id, out, args.clock, args.planner, args.deadline,
                   args.period, parse_params(args.param), tuple(args.human or ()), args.http_port,
                   getattr(args, "robots", None))


def _check_pages(args: argparse.Namespace, setup) -> None:
    """A whole run's pages: --view-port needs the launched run; a busy port is refused before anything starts."""
    from .runtime.launcher import check_http_port

    view_port = getattr(args, "view_port", None)
    if view_port is not None and args.transport != "zenoh":
        raise ValueError(f"--view-port serves the live view of a launched run; it needs --transport zenoh, "
                         f"not {args.transport}")
    humans = set(args.human or ()) | set(setup.humans)
    if len(humans) == 1 and args.transport == "zenoh":
        check_http_port(args.http_port)
    if view_port:
        check_http_port(view_port, "--view-port")


def cmd_run(args: argparse.Namespace) -> int:
    from .runtime.launcher import Launcher, new_run_id, run_inproc

    logging.basicConfig(level=os.environ.get("PCM_LOG_LEVEL", "WARNING"), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        spec = _spec(args, check_run_id(args.run_id) if args.run_id is not None else new_run_id())
        setup, initial = resolve(spec)
        if args.service is None:
            _check_pages(args, setup)
        if args.service in (None, "recorder"):  # a whole run, or the process that writes the recording
            check_out(spec.out)
        if args.service == "gateway":
            gateway_robot(spec, setup, args.agent)
        if args.service or args.connect:
            own = "launcher" if not args.service else (
                service_user(args.service, args.agent) if args.agent or args.service not in ("agent", "human", "gateway")
                else None)
            client = client_credentials(args.user, args.credentials, own)
    except (ValueError, HttpPortError) as exc:  # ScenarioError, a bad --param, an unwritable --out, a busy port
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.service:
        if not args.connect:
            print("error: --service needs --connect ENDPOINT (the router to join)", file=sys.stderr)
            return 2
        try:
            return asyncio.run(serve_on(args.service, spec, args.connect, args.agent, client["user"],
                                        client["password"], robot_address=getattr(args, "robot_address", None)))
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
    if args.transport == "direct":
        rc = _run_direct(setup, initial, spec)
    elif args.transport == "inproc":
        rc, _ = asyncio.run(run_inproc(spec))
    else:
        try:
            rc = asyncio.run(Launcher(spec, args.connect, user=args.user, credentials=args.credentials,
                                      view_port=getattr(args, "view_port", None)).run())
        except HttpPortError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except (BusError, CredentialsError) as exc:
            print(f"error: {exc} at {args.connect or 'the embedded router'}", file=sys.stderr)
            return 2
    print(f"# finished in {time.perf_counter() - start:.2f} s with exit code {rc}; "
          f"recording and summary in {spec.out}", flush=True)
    return rc


def cmd_estop(args: argparse.Namespace) -> int:
    from .cozmo_gateway.main import estop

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

    from .runtime.launcher import TickTable, run_summary, tick_incidents, write_outputs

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


def _replay_setup_named(args: argparse.Namespace, recorded, rec: Path):
    """The setup a user named for a replay: the recording's condition and seed where they gave none; a
    scenario or condition that contradicts the recording's summary.json is refused."""
    from .ui.view import ViewError

    if recorded is not None:
        args.condition = args.condition or recorded.condition
        if args.seed is None:
            args.seed = json.loads((rec.parent / "summary.json").read_text()).get("seed", 0)
    args.seed = 0 if args.seed is None else args.seed
    setup = resolve(_spec(args, "replay"))[0]
    if recorded is not None and (setup.scenario, setup.condition) != (recorded.scenario, recorded.condition):
        raise ViewError(f"{rec} records {recorded.scenario} / {recorded.condition}, not {setup.scenario} / "
                        f"{setup.condition}; leave the scenario out to view the recording's own")
    return setup


def cmd_view(args: argparse.Namespace) -> int:
    from .ui.view import ViewError, ViewService, live_bus, recording_path, replay_setup

    async def go() -> None:
        if args.replay:
            rec = recording_path(args.replay)
            setup = replay_setup(rec)
            if args.scenario:
                setup = _replay_setup_named(args, setup, rec)
            await ViewService(None, "replay", setup, rec).run(args.http_port)
            return
        if not args.connect:
            raise ViewError("a live view needs --connect ENDPOINT (or --replay FILE)")
        args.seed = 0 if args.seed is None else args.seed
        setup = resolve(_spec(args, args.run_id or "*"))[0] if args.scenario else None
        client = client_credentials(args.user, args.credentials, "view")
        with live_bus(args.connect, client["user"], client["password"], asyncio.get_running_loop()) as bus:
            await ViewService(bus, args.run_id or "*", setup).run(args.http_port)

    try:
        asyncio.run(go())
    except KeyboardInterrupt:
        return 130
    except (ViewError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the page's port
        from .agent.human import http_port_error

        print(f"error: {http_port_error(args.http_port, exc)}", file=sys.stderr)
        return 2
    except (CredentialsError, BusError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_markers(args: argparse.Namespace) -> int:
    """Printable PNGs of every marker of a map, at a given resolution, with their white margin."""
    import cv2

    from .cozmo_gateway.markers import MarkerMap, MarkerMapError, marker_image

    try:
        marker_map = MarkerMap.from_toml(args.map)
    except (MarkerMapError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for m in marker_map:
        side_px = int(round(m.side_m / 0.0254 * args.dpi))
        img = marker_image(marker_map.dictionary, m.marker_id, side_px, quiet_zone_px=max(1, side_px // 4))
        path = out / f"marker_{m.marker_id:03d}.png"
        cv2.imwrite(str(path), img)
        print(f"{path}: print at {args.dpi} dpi, black square {m.side_m * 1000:.1f} mm")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from .tools.inspection import inspect_table

    try:
        print(inspect_table(Path(args.recording)))
    except FileNotFoundError:
        print(f"error: {args.recording}: no such file", file=sys.stderr)
        return 2
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from .science.analysis import rebuild
    from .science.experiment import MECHANISM_TRIALS, run_experiment

    try:
        load_scenario(args.scenario)
        params = parse_params(args.param)
        check_out(Path(args.out))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    start = time.perf_counter()
    run_experiment(args.scenario, out, args.trials, args.seed, args.jobs, args.transport, params=params,
                   mechanism_trials=_probes(args, MECHANISM_TRIALS))
    stats = rebuild(out)
    _print_summary(stats)
    print(f"# {time.perf_counter() - start:.1f} s; metrics.csv, stats.json, figures/ and report.md in {out}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .science.analysis import rebuild
    from .science.experiment import MECHANISM_TRIALS, run_experiment
    from pcm_lib.scenario import PAPER_SITUATIONS

    out = Path(args.out)
    try:
        params = parse_params(args.param)
        check_out(out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    for sit in PAPER_SITUATIONS:
        run_experiment(sit, out / sit, args.trials, args.seed, args.jobs, args.transport, params=params,
                       mechanism_trials=_probes(args, MECHANISM_TRIALS))
    stats = write_combined_report(out, rebuild(out), time.perf_counter() - start)
    _print_summary(stats)
    print(f"# {time.perf_counter() - start:.1f} s; report in {out / 'report.md'}")
    return 0


def _probes(args: argparse.Namespace, default: int) -> int:
    """Trials per condition to probe: --mechanism-trials, else the experiment's default."""
    return default if args.mechanism_trials is None else args.mechanism_trials


def write_combined_report(out: Path, stats: list[dict], seconds: float | None = None) -> list[dict]:
    sections = [(out / s["situation"] / "report.md").read_text() for s in stats]
    ok = sum(c["agree"] for s in stats for c in s["paper_comparison"])
    total = sum(len(s["paper_comparison"]) for s in stats)
    head = ["# Reproduction of Rudrauf et al. (2021), situations 1-4", "",
            f"{ok} of {total} effects reported by the paper agree in sign with p < 0.001 (paper |t| > 10) "
            "or p < 0.05 (weaker effects)." + (f" Wall time {seconds:.0f} s." if seconds else ""), ""]
    text = "\n".join(head) + "\n" + "\n".join(
        sec.replace("](figures/", f"]({s['situation']}/figures/") for sec, s in zip(sections, stats))
    (out / "report.md").write_text(text)
    (out / "stats.json").write_text(json.dumps(stats, indent=1))
    return stats


def _print_summary(stats: list[dict]) -> None:
    for s in stats:
        for c in s["paper_comparison"]:
            name = c["metric"] + (f" {c['target']}" if c["target"] else "")
            print(f"{s['situation']:>11} {name:<15} paper t={c['paper']['t']:+8.2f}  ours t={c['ours']['t']:+8.2f} "
                  f"(df {c['ours']['df']}, p={c['ours']['p']:.2g})  {'agree' if c['agree'] else 'DISAGREE'}")


def cmd_report(args: argparse.Namespace) -> int:
    from .science.analysis import rebuild

    out = Path(args.directory)
    try:
        stats = rebuild(out)
    except FileNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if len(stats) > 1 or not (out / "metrics.csv").exists():
        write_combined_report(out, stats)
    _print_summary(stats)
    return 0


def _experiment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=COUNT, default=100)
    p.add_argument("--seed", type=NATURAL, default=0)
    p.add_argument("--jobs", type=COUNT, default=os.cpu_count() or 1)
    p.add_argument("--transport", choices=["direct", "inproc", "zenoh"], default="direct",
                   help="direct: the pure loop (fastest); inproc / zenoh: the services on a bus (same metrics)")
    p.add_argument("--out", required=True)
    p.add_argument("--param", action="append", metavar="KEY=VALUE", help="override a model parameter (repeatable)")
    p.add_argument("--mechanism-trials", type=NATURAL, metavar="N",
                   help="trials per condition whose decisions are probed into mechanisms.csv "
                        "(default 30, at most --trials; 0: no probes)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="pcm", description="Projective Consciousness Model agents")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario (every service, or one with --service)")
    p.add_argument("scenario", help="situation1..situation4, crowd, or a scenario TOML file")
    p.add_argument("--condition", help="condition name (default: the scenario's first)")
    p.add_argument("--seed", type=NATURAL, default=0, help="fixes every random choice of the run (default 0)")
    p.add_argument("--out", help="directory for run.mcap, summary.json, trajectory.json")
    connection_args(p, connect_help="join this Zenoh router (e.g. tcp/10.0.0.5:7447) instead of an embedded one")
    p.add_argument("--transport", choices=["zenoh", "inproc", "direct"], default="zenoh",
                   help="zenoh: a process per service; inproc: the same services in one process; "
                        "direct: the pure pcm_lib loop")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (default): each tick waits for every agent; realtime: a tick every --period s")
    p.add_argument("--deadline", type=SECONDS, default=10.0, help="lockstep: seconds to wait for the agents' moves")
    p.add_argument("--period", type=SECONDS, default=0.5, help="realtime: seconds per tick")
    p.add_argument("--planner", choices=["fast", "reference"], default="fast",
                   help="fast (default): the vectorised planner; reference: its node-by-node oracle (same moves)")
    p.add_argument("--service", choices=SERVICES, help="run only this service (with --connect)")
    p.add_argument("--agent", help="the agent id, with --service agent")
    p.add_argument("--run-id", help="run id shared by every service of a run")
    p.add_argument("--param", action="append", metavar="KEY=VALUE", help="override a model parameter (repeatable)")
    p.add_argument("--human", action="append", metavar="AGENT", help="a person plays this agent (repeatable)")
    p.add_argument("--http-port", type=PORT, default=0, help="port of a human's page (loopback)")
    p.add_argument("--view-port", type=PORT, help="serve the live view of this run on this loopback port (0: any)")
    p.add_argument("--robots", help="robots.toml: bodies played by (physical or simulated) Cozmo robots")
    p.add_argument("--robot-address", help="with --service gateway: the robot's HOST:PORT instead of the file's")
    p.set_defaults(func=cmd_run)
    es = sub.add_parser("estop", help="stop every robot on a router now (latched until --release)")
    connection_args(es, required=True, connect_help="the Zenoh router the gateways are on")
    es.add_argument("--reason", default="pcm estop")
    es.add_argument("--release", action="store_true", help="lift the emergency stop")
    es.set_defaults(func=cmd_estop)
    h = sub.add_parser("human", help="take an agent's place on a running bus, from a web page")
    h.add_argument("scenario")
    h.add_argument("--agent", required=True)
    connection_args(h, required=True, connect_help="the run's Zenoh router")
    h.add_argument("--run-id", required=True)
    h.add_argument("--condition")
    h.add_argument("--seed", type=NATURAL, default=0)
    h.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    h.add_argument("--deadline", type=SECONDS, default=10.0)
    h.add_argument("--http-port", type=PORT, default=0)
    h.set_defaults(func=cmd_human)
    e = sub.add_parser("experiment", help="every condition of a scenario for N trials, then statistics")
    e.add_argument("scenario")
    _experiment_args(e)
    e.set_defaults(func=cmd_experiment)
    r = sub.add_parser("reproduce", help="the paper's four situations, their statistics, figures and report")
    _experiment_args(r)
    r.set_defaults(func=cmd_reproduce)
    rp = sub.add_parser("report", help="rebuild stats.json, figures and report.md from metrics.csv")
    rp.add_argument("directory")
    rp.set_defaults(func=cmd_report)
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
    v.add_argument("--http-port", type=PORT, default=0, help="the page's loopback port (default 0: any free port)")
    v.set_defaults(func=cmd_view, out=None, clock="lockstep", planner="fast", deadline=10.0, period=0.5,
                   param=None, human=None)
    mk = sub.add_parser("markers", help="printable images of the ArUco markers of a marker map")
    mk.add_argument("map", help="a marker map TOML (see services/cozmo_gateway/marker_map.example.toml)")
    mk.add_argument("--out", required=True)
    mk.add_argument("--dpi", type=COUNT, default=300)
    mk.set_defaults(func=cmd_markers)
    from .cozmo_gateway import calibration

    calibration.add_parser(sub)
    rep = sub.add_parser("replay", help="drive robots through a recorded run (the paper's offline mode)")
    rep.add_argument("recording", help="DIR/run.mcap")
    rep.add_argument("--robots", required=True, help="robots.toml: which bodies the robots re-enact")
    rep.add_argument("--speed", type=SECONDS, default=1.0, help="speed factor on the recording's timing")
    rep.add_argument("--pause", type=_number(float, 0.0), default=0.0, help="seconds to wait after each tick")
    rep.add_argument("--step", action="store_true", help="wait for Enter before each tick")
    rep.add_argument("--from", dest="from_tick", type=NATURAL, default=0, help="first tick")
    rep.add_argument("--to", dest="to_tick", type=NATURAL, help="last tick")
    connection_args(rep, connect_help="a Zenoh router to use instead of an embedded one")
    rep.add_argument("--out", help="where replay.json goes (default: DIR/replay)")
    rep.set_defaults(func=lambda a: __import__("services.tools.replay", fromlist=["main"]).main(a))
    # pcm sweep: parameter sweeps on Dask (services/science/sweep.py, docs/sweeps.md)
    sw = sub.add_parser("sweep", help="a grid or SALib design over model parameters, each point an experiment, "
                                      "on a Dask cluster; --analyse DIR: sensitivity and heat maps")
    sw.add_argument("spec", nargs="?", help="the sweep's spec (TOML, docs/sweeps.md)")
    sw.add_argument("--out", help="the sweep's folder (rerun with the same one to resume)")
    sw.add_argument("--scheduler", help="an existing Dask scheduler, tcp://HOST:8786 (default: a local cluster)")
    sw.add_argument("--workers", type=int, help="workers of the local cluster (default: one per core)")
    sw.add_argument("--analyse", metavar="DIR", help="analyse a sweep's results instead of running one")
    sw.set_defaults(func=lambda a: __import__("services.science.sweep", fromlist=["main"]).main(a))
    q = sub.add_parser("inspect", help="print a per-tick table of a recording")
    q.add_argument("recording", help="a run.mcap (its continuations run.1.mcap, ... follow) or a run directory")
    q.set_defaults(func=cmd_inspect)
    x = sub.add_parser("explain", help="one agent's decision at one tick of a recording, in words and numbers")
    x.add_argument("recording", help="a run.mcap (its continuations follow) or a run directory")
    x.add_argument("--agent", required=True)
    x.add_argument("--tick", type=int, required=True)
    x.set_defaults(func=lambda a: __import__("services.tools.explain", fromlist=["main"]).main(a.recording, a.agent,
                                                                                             a.tick))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # `pcm explain ... | head`: the reader has what it wanted
        # the interpreter flushes stdout again at exit; point it at /dev/null so that flush cannot fail
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
