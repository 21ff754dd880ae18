"""One service lifecycle: ``serve(service)`` in real processes, the bus as a context manager, the shared
connection options, child processes (spawn / reap) and the robots' driver (``RobotBodies``)."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from pcm_lib import topics
from pcm_lib.messages import Heartbeat, RobotCommand, RobotOutcome, RobotPose
from services.cli import build_parser
from services.runtime.base import STOPPED, Service
from services.runtime.bus import Hub, InProcBus, ZenohBus, open_router, zenoh_config
from services.runtime.procs import free_port, reap, spawn
from services.world.robots import RobotBodies

ROOT = Path(__file__).parent.parent


def wait_until(predicate, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)


@pytest.fixture
def router():
    port = free_port()
    with open_router(port):
        yield f"tcp/127.0.0.1:{port}"


class Tokens:
    """The liveliness tokens of a run, as a separate session on the router sees them."""

    def __init__(self, session: zenoh.Session, run_id: str):
        self.alive: set[str] = set()
        self.lock = threading.Lock()
        self.sub = session.liveliness().declare_subscriber(topics.all_alive(run_id), self._on, history=True)

    def _on(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)

    def has(self, name: str) -> bool:
        with self.lock:
            return name in self.alive


@pytest.mark.parametrize("kind, agent", [("agent", "agent1"), ("perception", None), ("world", None)])
def test_sigterm_stops_a_service_process_with_143_and_it_leaves_the_bus(tmp_path, router, kind, agent):
    """A service process that is waiting (for the world, or for the others) ends on SIGTERM with 143
    and its liveliness token goes."""
    run_id = f"stop-{kind}"
    argv = [sys.executable, "-m", "services.cli", "run", "situation1", "--service", kind, "--run-id", run_id,
            "--out", str(tmp_path / "run"), "--connect", router] + (["--agent", agent] if agent else [])
    with zenoh.open(zenoh_config(connect=router)) as session:
        tokens = Tokens(session, run_id)
        proc = subprocess.Popen(argv, cwd=ROOT)
        try:
            wait_until(lambda: tokens.has(agent or kind) or proc.poll() is not None)
            assert proc.poll() is None, f"{kind} exited with {proc.returncode} before joining"
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(60) == STOPPED
            wait_until(lambda: not tokens.has(agent or kind))
        finally:
            if proc.poll() is None:
                proc.kill()


HUNG = textwrap.dedent("""
    import asyncio, sys, threading
    from pathlib import Path
    from services.runtime.base import Service
    from services.runtime.bus import Hub, InProcBus
    from services.runtime.node import serve

    class Hung(Service):
        async def run(self):
            Path(sys.argv[1]).write_text("running")
            await asyncio.Event().wait()

        def close(self):
            Path(sys.argv[1]).write_text("closing")
            threading.Event().wait()  # a clean stop that never finishes

    async def main():
        return await serve(Hung(InProcBus(Hub()), "r", "hung"))

    sys.exit(asyncio.run(main()))
""")


def test_a_service_whose_stop_hangs_still_ends_with_143(tmp_path):
    """``serve``: SIGTERM cancels ``run``; ``close`` runs, and when it never returns the process exits 143
    anyway (after ``STOP_GRACE_S``) instead of hanging."""
    flag = tmp_path / "state"
    proc = subprocess.Popen([sys.executable, "-c", HUNG, str(flag)], cwd=ROOT)
    try:
        wait_until(lambda: flag.exists() and flag.read_text() == "running")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == STOPPED
        assert flag.read_text() == "closing"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_bus_closed_by_its_with_block_takes_its_token_away(router):
    """``with ZenohBus(...) as bus``: what it declared lives inside the block and is gone after it."""
    with zenoh.open(zenoh_config(connect=router)) as session:
        tokens = Tokens(session, "ctx")

        async def go() -> None:
            with ZenohBus(zenoh_config(connect=router)) as bus:
                bus.declare_alive(topics.alive("ctx", "probe"))
                while not tokens.has("probe"):
                    await asyncio.sleep(0.02)
                with bus as same:
                    assert same is bus
            assert bus._closed
            bus.close()  # closing again does nothing

        asyncio.run(go())
        wait_until(lambda: not tokens.has("probe"))


@pytest.mark.parametrize("command", [["run", "situation1"], ["estop"], ["human", "situation1", "--agent", "agent1",
                                                                        "--run-id", "r"], ["view"],
                                     ["replay", "run.mcap", "--robots", "robots.toml"]])
def test_every_command_that_joins_a_router_takes_the_same_connection_options(command):
    args = build_parser().parse_args(command + ["--connect", "tcp/127.0.0.1:7447", "--user", "u",
                                                "--credentials", "cred"])
    assert (args.connect, args.user, args.credentials) == ("tcp/127.0.0.1:7447", "u", "cred")


def test_gateway_process_takes_the_same_connection_options(capsys):
    from services.cozmo_gateway.main import main

    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert all(opt in out for opt in ("--connect ENDPOINT", "--user", "--credentials FILE"))


def test_reap_kills_a_child_that_ignores_sigterm(tmp_path):
    flag = tmp_path / "ready"
    code = ("import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "open(sys.argv[1], 'w').close(); time.sleep(600)")

    async def go() -> tuple[int, int]:
        stubborn = await spawn([sys.executable, "-c", code, str(flag)])
        polite = await spawn([sys.executable, "-c", "import time; time.sleep(600)"])
        while not flag.exists():
            await asyncio.sleep(0.02)
        return await reap(stubborn, term_timeout_s=0.5), await reap(polite)

    assert asyncio.run(go()) == (-signal.SIGKILL, -signal.SIGTERM)


def test_robot_bodies_take_only_their_gateways_word_and_the_latest_move():
    """The driver of the robots (the world's, a replay's): poses and outcomes only from the body's own
    gateway, an outcome only for the latest move sent; one move counter; a heartbeat naming the tick."""

    async def go():
        hub = Hub()
        loop = asyncio.get_running_loop()
        changed = asyncio.Event()
        driver = Service(InProcBus(hub, loop), "r", "world")
        bodies = RobotBodies(driver, ("agent1", "agent2"), changed, heartbeat_s=0.01)
        bodies.watch()
        gw = InProcBus(hub, loop)
        heard: list[tuple[str, bytes]] = []
        gw.subscribe("pcm/r/robot/**", lambda k, p: heard.append((k, p)))

        def pose(body: str, sender: str, x: float) -> None:
            gw.publish(topics.robot_pose("r", body), RobotPose.make(
                run_id="r", tick=-1, sender=sender, body=body, pose=(x, 0.0, 0.0), source="markers",
                position_sigma_m=0.01, heading_sigma_rad=0.01).encode())

        def outcome(body: str, move_id: int) -> None:
            gw.publish(topics.robot_outcome("r", body), RobotOutcome.make(
                run_id="r", tick=0, sender=topics.gateway(body), body=body, move_id=move_id, status="done",
                reason="", pose=(0.1, 0.0, 0.0), seconds=0.5).encode())

        pose("agent1", "gateway-agent1", 0.25)
        pose("agent2", "gateway-agent1", 9.0)  # another body's gateway speaking for agent2
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        assert bodies.measured("agent1") == (0.25, 0.0, 0.0) and bodies.measured("agent2") is None
        assert bodies.localised("agent1", 0.02) and not bodies.localised("agent1", 0.005)
        assert sum(driver.rejected.values()) == 1
        first = bodies.command("agent1", 0, 0.06, 0.0, (0.31, 0.0, 0.0))
        second = bodies.command("agent2", 0, 0.0, 0.5, (0.0, 0.0, 0.5))
        assert (first, second) == (1, 2)
        outcome("agent2", first)  # not agent2's move
        outcome("agent1", first)
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        assert bodies.outcome("agent1").move_id == first and bodies.outcome("agent2") is None
        bodies.command("agent1", 1, 0.06, 0.0, (0.37, 0.0, 0.0))
        assert bodies.outcome("agent1") is None  # the new move has no outcome yet
        bodies.start(lambda: 7)
        while not any(k.endswith("/robot/heartbeat") for k, _ in heard):
            await asyncio.sleep(0.01)
        bodies.stop(8, "run finished")
        await asyncio.sleep(0)  # deliveries are scheduled on the loop, never re-entrant
        beats = [Heartbeat.decode(p) for k, p in heard if k.endswith("/robot/heartbeat")]
        commands = [RobotCommand.decode(p) for k, p in heard if "/command" in k]
        assert {b.tick for b in beats} == {7} and {b.sender for b in beats} == {"world"}
        assert [c.move_id for c in commands] == [1, 2, 3]
        assert any(k.endswith("/robot/stop") for k, _ in heard)

    asyncio.run(go())
