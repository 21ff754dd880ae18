"""Launched runs with a simulated Cozmo, as a robotics user runs them from docs/robots.md.

A gateway marked ``external`` in the robots file is not started by the launcher:
it is started by hand as its own ``pcm run ... --service gateway`` process, with
the credentials file the launcher names, on the router endpoint the robots file
gives, and the run waits for it.  An emergency stop in the middle of a run makes
every later move of the robot fail: each such tick is an incident naming the
robot and the run is not completed.  Everything on loopback.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from services.cli import build_parser
from services.cozmo_gateway.geometry import Pose2D
from services.cozmo_gateway.markers import MarkerMap
from services.cozmo_gateway.robots_file import DEFAULT_ARENA, RobotsFileError, load_robots, router_listen
from services.cozmo_gateway.sim.fake_robot import FakeCozmo
from services.cozmo_gateway.placement import TOLERANCE_M, main as placement_main, placements
from services.runtime.node import RunSpec, resolve
from services.runtime.procs import free_port
from services.cozmo_gateway.robot_launch import router_endpoints
from services.runtime.recorder import read_messages

from test_bus import short_scenario


class Output:
    """A process's stdout, read line by line in a thread, for a test to wait on."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self.thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, predicate, timeout: float) -> str | None:
        """The first line that ``predicate`` holds for, waiting up to ``timeout`` s (None: none came)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.lines):
                if predicate(line):
                    return line
            time.sleep(0.05)
        return None


def _launch(scen: str, robots, out, run_id: str, condition: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.cli", "run", scen, "--condition", condition, "--robots",
                             str(robots), "--out", str(out), "--seed", "0", "--run-id", run_id],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stderr(proc: subprocess.Popen) -> str:
    try:
        return proc.communicate(timeout=5)[1][-3000:]
    except (subprocess.TimeoutExpired, ValueError):
        return ""


def test_an_external_gateway_started_by_hand_on_the_files_router_endpoint_completes_the_run(tmp_path):
    scen = short_scenario(tmp_path, "situation1", 6)
    x, y, th = resolve(RunSpec(scen, "dp1", 0, "x", tmp_path))[1][0]
    # the robot (simulated, on loopback) is put 8 cm from where the scenario starts agent1
    fake = FakeCozmo(MarkerMap.from_toml(DEFAULT_ARENA), Pose2D(x - 0.08, y, th), seed=2)
    host, robot_port = fake.start()
    port = free_port()
    robots = tmp_path / "robots.toml"
    robots.write_text(f'[robots.cozmo1]\nbody = "agent1"\nexternal = true\naddress = "{host}:{robot_port}"\n\n'
                      f'[router]\nlisten = "tcp/127.0.0.1:{port}"\n')
    out = tmp_path / "run"
    launcher = _launch(scen, robots, out, "ext1", "dp1")
    said = Output(launcher)
    gateway = None
    try:
        # before anything waits: where to put the robot, and how to start its gateway (the router the robots
        # file names, and which credentials file to copy)
        line = said.wait_for(lambda s: "--service gateway" in s, 120)
        assert line is not None, said.lines[-20:]
        assert f"--connect tcp/127.0.0.1:{port}" in line and "--agent agent1" in line, line
        place = [s for s in said.lines if s.startswith("# place agent1 (cozmo1) at")]
        assert place and f"x = {x:+.3f} m, y = {y:+.3f} m" in place[0], said.lines
        cred = out / "credentials" / line.rsplit("--credentials ", 1)[1].split()[0]
        assert cred.is_file(), line
        time.sleep(1.0)  # the launcher must not have started a gateway of its own meanwhile
        gateway = subprocess.Popen([sys.executable, "-m", "services.cli", "run", scen, "--condition", "dp1",
                                    "--seed", "0", "--run-id", "ext1", "--service", "gateway", "--agent", "agent1",
                                    "--robots", str(robots), "--connect", f"tcp/127.0.0.1:{port}",
                                    "--credentials", str(cred), "--out", str(tmp_path / "gw")],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert launcher.wait(240) == 0, "\n".join(said.lines[-30:]) + _stderr(launcher)
        assert gateway.wait(30) == 0, _stderr(gateway)  # it ends with the world's final state
    finally:
        for p in (launcher, gateway):
            if p is not None and p.poll() is None:
                p.kill()
        fake.stop()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["ticks_completed"] == 6 and summary["incidents"] == []
    assert "gateway:agent1" not in summary["processes"] and summary["endpoint"] == f"tcp/127.0.0.1:{port}"
    # the world said where it found the robot, and that it is off its placement
    assert any(s.startswith("# agent1 localised at") for s in said.lines), said.lines
    off = [s for s in said.lines if s.startswith("# agent1 starts ")]
    assert off and 6.0 < float(off[0].split()[3]) < 10.0, said.lines


def test_an_emergency_stop_mid_run_is_an_incident_per_tick_naming_the_robot_and_the_run_is_not_completed(tmp_path):
    scen = short_scenario(tmp_path, "situation1", 12)
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\nseed = 2\n')
    out = tmp_path / "run"
    launcher = _launch(scen, robots, out, "stop1", "dp3")
    said = Output(launcher)
    try:
        line = said.wait_for(lambda s: s.startswith("# emergency stop: pcm estop"), 120)
        assert line is not None, said.lines[-20:]
        estop = line.split(": ", 1)[1].split()[1:]  # as printed, without 'pcm'
        assert said.wait_for(lambda s: s.split()[:1] == ["2"], 180) is not None, said.lines[-20:]
        r = subprocess.run([sys.executable, "-m", "services.cli", *estop], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        rc = launcher.wait(300)
        err = _stderr(launcher)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert rc == 1, "\n".join(said.lines[-30:]) + err
    assert "robot's move stopped (agent1: estop" in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["completed"] and summary["ticks_completed"] == 12
    stopped = [i["tick"] for i in summary["incidents"] if i.get("robots_stopped") == {"agent1": "estop"}]
    print("ticks with agent1's move stopped:", stopped)
    assert stopped and min(stopped) >= 2
    # the stop is latched: every outcome from the first stopped tick on failed 'estop', and each of those
    # ticks is an incident
    outcomes = [json.loads(d) for _, sch, _, d in read_messages(out / "run.mcap") if sch == "pcm.RobotOutcome"]
    later = [o for o in outcomes if o["tick"] >= min(stopped)]
    assert later and all((o["status"], o["reason"]) == ("failed", "estop") for o in later)
    assert sorted({o["tick"] for o in later}) == stopped


def test_placements_print_each_physical_robots_start_pose_for_the_seed(tmp_path, capsys):
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent2"\naddress = "172.31.1.1:5551"\n'
                      '[robots.sim]\nbody = "agent1"\nfake = true\n')
    lines = placements("situation1", "dp3", 4, str(robots))
    assert len(lines) == 1 and lines[0].startswith("place agent2 (cozmo1) at")  # the fake one is placed by the run
    _, initial, _ = resolve(RunSpec("situation1", "dp3", 4, "x", tmp_path))
    x, y = initial[1][:2]
    assert f"x = {x:+.3f} m, y = {y:+.3f} m" in lines[0] and f"within {100 * TOLERANCE_M:.0f} cm" in lines[0]
    assert "head's pivot" in lines[0]
    other = placements("situation1", "dp3", 5, str(robots))
    assert other != lines  # the start pose is the seed's
    assert placement_main(["situation1", "--condition", "nope"]) == 2
    assert "unknown condition 'nope'" in capsys.readouterr().err


def test_the_compose_gateway_is_a_pcm_gateway_command_with_its_secret_off_the_command_line():
    yaml = pytest.importorskip("yaml")
    root = Path(__file__).resolve().parents[1]
    text = (root / "compose" / "gateway.yml").read_text()
    gw = yaml.safe_load(text)["services"]["gateway"]
    # the command as compose hands it over with the variables' defaults, parsed by pcm's own parser
    argv = [re.sub(r"\$\{(\w+):-([^}]*)\}", r"\2", a) for a in gw["command"]]
    args = build_parser().parse_args(argv)
    assert (args.command, args.service, args.agent, args.robots) == ("run", "gateway", "agent1", "/robots/robots.toml")
    assert args.connect == "tcp/127.0.0.1:7447" and args.credentials == "/run/secrets/gateway"
    assert gw["secrets"] == ["gateway"] and gw["network_mode"] == "host"  # the robot is on the host's Wi-Fi
    assert gw["build"]["args"]["EXTRAS"] == "[cozmo]" and "ARG EXTRAS" in (root / "compose" / "Dockerfile").read_text()
    assert "PASSWORD" not in text and "--password" not in text


def test_the_robots_files_external_and_router_fields_are_checked_naming_the_field(tmp_path):
    p = tmp_path / "robots.toml"
    p.write_text('[robots.c1]\nbody = "agent1"\nexternal = true\n[router]\nlisten = "tcp/0.0.0.0:7447"\n')
    assert load_robots(p)["c1"].external and router_listen(p) == "tcp/0.0.0.0:7447"
    assert router_endpoints(str(p), free_port) == ("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7447")
    assert router_endpoints(None, lambda: 5000) == ("tcp/127.0.0.1:5000",) * 2
    for text, field in [('[router]\nlisten = "0.0.0.0:7447"\n', r"router\.listen"),
                        ('[router]\nport = 7447\n', r"router\.listen"),
                        ('[routers]\n', r"unknown table"),
                        ('[robots.c1]\nfake = true\nexternal = true\n', r"robots\.c1\.address")]:
        p.write_text('[robots.c1]\nbody = "agent1"\n' + text if "robots.c1" not in text else
                     text.replace("[robots.c1]\n", '[robots.c1]\nbody = "agent1"\n'))
        with pytest.raises(RobotsFileError, match=field):
            load_robots(p)


def test_the_world_reports_the_localisation_as_it_goes_and_a_robot_away_from_its_placement(capsys):
    from pcm_lib import topics
    from pcm_lib.messages import RobotPose
    from services.runtime.bus import Hub, InProcBus
    from services.world.service import WorldService

    async def go() -> tuple[list[str], list[str]]:
        loop = asyncio.get_running_loop()
        hub = Hub()
        setup, initial, _ = resolve(RunSpec("situation1", "dp3", 0, "r", Path(".")))
        world = WorldService(InProcBus(hub, loop), "r", setup, initial, physical=("agent1",))
        world.robots.progress_s = 0.1
        world.watch()
        gateway = InProcBus(hub, loop)
        x, y, th = (float(v) for v in initial[0])

        def pose(sigma: float, dx: float) -> None:
            gateway.publish(topics.robot_pose("r", "agent1"), RobotPose.make(
                run_id="r", tick=-1, sender="gateway-agent1", body="agent1", pose=(x + dx, y, th), source="markers",
                position_sigma_m=sigma, heading_sigma_rad=0.01, moving=False, picked_up=False, markers=[3, 4]).encode())

        async def feed() -> None:
            for _ in range(5):  # uncertain for half a second, then good, 8 cm from the placement
                pose(0.05, 0.0)
                await asyncio.sleep(0.1)
            pose(0.01, 0.08)

        feeding = asyncio.ensure_future(feed())
        found = await world.robots.start(lambda: -1, 5.0)
        await feeding
        world.robots.stop(-1, "test")
        # a robot never localised is named, after its progress was said
        world2 = WorldService(InProcBus(Hub(), loop), "r2", setup, initial, physical=("agent1",))
        world2.robots.progress_s = 0.1
        world2.watch()
        lost = await world2.robots.start(lambda: -1, 0.35)
        return found, lost

    found, lost = asyncio.run(go())
    out = capsys.readouterr().out.splitlines()
    assert found == [] and lost == ["agent1"]
    assert any(s.startswith("# localising agent1: at (") and "sigma 50 mm (needs 20 mm; markers in view: [3, 4]" in s
               for s in out), out
    assert any(s.startswith("# agent1 localised at (") and "sigma 10 mm" in s for s in out), out
    assert any(s.startswith("# agent1 starts 8.0 cm and 0 deg from its placement") for s in out), out
    assert any(s.startswith("# localising agent1: no pose from its gateway yet") for s in out), out
