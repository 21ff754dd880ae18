"""``pcm replay DIR/run.mcap --robots robots.toml``: drive robots through a recorded run.

The paper's offline mode: the run is decided already (by simulated or
physical bodies); the robots of the robots file re-enact their bodies'
recorded trajectories.  Each tick, every robot gets the move that takes it
from where it is *measured* to be to the pose recorded for the next tick
(turn to the recorded heading, then drive along it), so drift does not
accumulate.  Ticks follow the recording's own timing divided by ``speed``
(a robot slower than that makes the tick longer), plus ``pause`` seconds
after each; ``step`` waits for Enter instead.  The gateways are started here
(and a simulated Cozmo for a robot with ``fake = true``), on an embedded
router unless ``--connect`` is given (then as ``--user`` with
``--credentials``); they die with the replay (``runtime.procs``).  The robots
are driven through ``world.robots.RobotBodies``, as the world drives them in a
run: the same commands, heartbeat and stop.  ``replay.json`` in ``--out``
holds, per tick and robot, the recorded and the measured pose.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import signal
import sys
import time
import uuid
from pathlib import Path

from ..runtime.base import Service, wait_until
from ..runtime.bus import BusError, ZenohBus, open_router, zenoh_config
from ..runtime.procs import free_port, free_udp_port, reap, spawn
from ..runtime.recorder import read_messages
from ..cozmo_gateway.robots_file import RobotDef, load_robots
from ..world.robots import RobotBodies


class ReplayError(ValueError):
    pass


def recorded_states(path: Path) -> list[tuple[int, float, dict[str, tuple[float, float, float]]]]:
    """(tick, log time s, poses) of each recorded world state, in tick order."""
    states = {}
    for _, schema, log_ns, payload in read_messages(path):
        if schema != "pcm.WorldState":
            continue
        msg = json.loads(payload)
        states.setdefault(msg["tick"], (msg["tick"], log_ns / 1e9, {k: tuple(v) for k, v in msg["poses"].items()}))
    if not states:
        raise ReplayError(f"{path}: no world states recorded")
    return [states[t] for t in sorted(states)]


def move_between(measured: tuple[float, float, float], target: tuple[float, float, float]) -> tuple[float, float]:
    """(forward, turn) of the model's kind of move (turn, then straight) from ``measured`` to ``target``."""
    turn = math.remainder(target[2] - measured[2], 2 * math.pi)
    forward = (target[0] - measured[0]) * math.cos(target[2]) + (target[1] - measured[1]) * math.sin(target[2])
    return forward, turn


class Replay:
    def __init__(self, recording: Path, robots: dict[str, RobotDef], out: Path, connect: str | None = None,
                 speed: float = 1.0, pause_s: float = 0.0, step: bool = False, first: int = 0,
                 last: int | None = None, min_forward_m: float = 0.01, min_turn_rad: float = math.radians(3.0),
                 user: str | None = None, password: str | None = None, credentials: str | None = None):
        """``connect``: a router to use instead of an embedded one, as ``user`` / ``password``;
        ``credentials``: the file the gateways started here take their own line from."""
        if speed <= 0:
            raise ReplayError("--speed must be positive")
        self.states = [s for s in recorded_states(recording) if s[0] >= first and (last is None or s[0] <= last)]
        if len(self.states) < 2:
            raise ReplayError(f"{recording}: fewer than two ticks in the range asked")
        bodies = set(self.states[0][2])
        self.robots = {r.body: r for r in robots.values()}
        for b in self.robots:
            if b not in bodies:
                raise ReplayError(f"robots file: body {b!r} is not in the recording ({', '.join(sorted(bodies))})")
        self.out, self.connect, self.client = out, connect, {"user": user, "password": password}
        self.credentials = credentials
        self.speed, self.pause_s, self.step = speed, pause_s, step
        self.min_forward_m, self.min_turn_rad = min_forward_m, min_turn_rad
        self.run_id = "replay-" + uuid.uuid4().hex[:8]
        self.procs: list[asyncio.subprocess.Process] = []
        self.rows: list[dict] = []
        self._changed = asyncio.Event()

    async def _until(self, predicate, timeout: float) -> bool:
        return await wait_until(predicate, self._changed, timeout)

    # -- processes ------------------------------------------------------------------------------
    async def _start_robots(self, endpoint: str, robots_file: Path) -> None:
        from ..cozmo_gateway.sim.fake_robot import launch_argv

        start = self.states[0][2]
        for body, r in self.robots.items():
            address = r.address
            if r.fake:
                argv, address = launch_argv(r, start[body], self.out / f"truth-{body}.jsonl", free_udp_port)
                self.procs.append(await spawn(argv))
            # a gateway dies of SIGTERM with the replay, on which it stops its robot's wheels first
            self.procs.append(await spawn([sys.executable, "-m", "services.cozmo_gateway", "--robots",
                                           str(robots_file), "--robot", r.name, "--run-id", self.run_id,
                                           "--connect", endpoint, "--robot-address", address]
                                          + (["--credentials", str(self.credentials)] if self.credentials else []),
                                          signal.SIGTERM))

    async def _stop_processes(self) -> None:
        for p in reversed(self.procs):  # gateways first (they stop their robot), then the fake robots
            await reap(p, term_timeout_s=10.0)

    # -- the replay -----------------------------------------------------------------------------
    async def run(self, robots_file: Path, echo=print) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as stack:  # closed in reverse: the bus, then the router
            endpoint = self.connect
            if endpoint is None:
                port = free_port()
                stack.enter_context(open_router(port))
                endpoint = f"tcp/127.0.0.1:{port}"
            bus = stack.enter_context(ZenohBus(zenoh_config(connect=endpoint, **self.client)))
            return await self._replay(Service(bus, self.run_id, "replay"), endpoint, robots_file, echo)

    async def _replay(self, driver: Service, endpoint: str, robots_file: Path, echo) -> int:
        bodies = RobotBodies(driver, tuple(self.robots), self._changed)
        bodies.watch()
        bodies.start()
        try:
            await self._start_robots(endpoint, robots_file)
            if not await self._until(lambda: all(bodies.localised(b, 0.05) for b in self.robots), 60.0):
                missing = [b for b in self.robots if b not in bodies.poses]
                raise ReplayError(f"no localised pose from the robot(s) of {', '.join(missing) or 'every body'}")
            echo(f"# replaying {len(self.states) - 1} ticks on {', '.join(self.robots)} (speed x{self.speed:g})")
            for (t0, at0, _), (t1, at1, poses1) in zip(self.states, self.states[1:]):
                if self.step:
                    await asyncio.to_thread(input, f"tick {t0}: Enter to play it ")
                row = await self._play_tick(bodies, t0, t1, poses1, (at1 - at0) / self.speed, echo)
                self.rows.append(row)
                echo(f"{t1:>6} " + "  ".join(f"{b}: {row[b]['status']:<6} error {1000 * row[b]['error_m']:6.1f} mm"
                                             for b in self.robots) + f"  ({row['seconds']:.2f} s)")
            (self.out / "replay.json").write_text(json.dumps(
                {"run_id": self.run_id, "speed": self.speed, "pause_s": self.pause_s, "ticks": self.rows}, indent=1))
            return 0
        finally:
            bodies.stop(-1, "replay finished")
            await asyncio.sleep(0.1)
            await self._stop_processes()

    async def _play_tick(self, bodies: RobotBodies, t0: int, t1: int, poses1: dict[str, tuple[float, float, float]],
                         duration_s: float, echo) -> dict:
        """Tick ``t0``: each robot moved from its measured pose to its recorded pose of ``t1``, then the rest of
        ``duration_s`` and the pause; its row of replay.json."""
        started = time.monotonic()
        sent = []
        for body in self.robots:
            fwd, turn = move_between(bodies.poses[body].pose, poses1[body])
            if abs(fwd) < self.min_forward_m and abs(turn) < self.min_turn_rad:
                continue
            sent.append(body)
            bodies.command(body, t0, max(-0.5, min(0.5, fwd)), turn, poses1[body])
        if not await self._until(lambda: all(bodies.outcome(b) for b in sent), 20.0):
            echo(f"# tick {t0}: no outcome from {[b for b in sent if not bodies.outcome(b)]}")
        await asyncio.sleep(0.15)  # a fresh pose after the move
        row = {"tick": t1, "seconds": None}
        for body in self.robots:
            meas = bodies.poses[body].pose
            out = bodies.outcome(body) if body in sent else None
            err = math.hypot(meas[0] - poses1[body][0], meas[1] - poses1[body][1])
            row[body] = {"recorded": poses1[body], "measured": meas, "error_m": err,
                         "status": out.status if out else ("stay" if body not in sent else "lost"),
                         "reason": out.reason if out else ""}
        wait = duration_s - (time.monotonic() - started)
        if wait > 0:
            await asyncio.sleep(wait)
        if self.pause_s:
            await asyncio.sleep(self.pause_s)
        row["seconds"] = time.monotonic() - started
        return row


def main(args) -> int:
    """``pcm replay`` (services/cli/tools.py declares its options)."""
    from ..runtime.security import client_credentials

    recording = Path(args.recording)
    try:
        robots = load_robots(args.robots)
        out = Path(args.out) if args.out else recording.parent / "replay"
        client = client_credentials(args.user, args.credentials, "replay") if args.connect else {}
        replay = Replay(recording, robots, out, args.connect, args.speed, args.pause, args.step, args.from_tick,
                        args.to_tick, credentials=args.credentials if args.connect else None, **client)
    except (ValueError, OSError) as exc:  # a bad recording, robots file or credentials file
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(replay.run(Path(args.robots)))
    except BusError as exc:
        print(f"error: {exc} at {args.connect or 'the embedded router'}", file=sys.stderr)
        return 2
    except ReplayError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
