"""The gateway end to end without a robot: pycozmo's real client against a fake Cozmo on loopback.

The fake robot speaks pycozmo's protocol over UDP (handshake, robot state,
camera chunks in the robot's own encoding); the gateway detects markers on
its rendered frames, fuses odometry, drives closed-loop moves and stops the
wheels when it must.  The last test runs situation 1 with the subject on the
simulated Cozmo behind the gateway, every service in its own process.
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
import zenoh

from pycozmo import camera as pycozmo_camera  # noqa: E402
from pycozmo import lights as pycozmo_lights  # noqa: E402
from PIL import Image  # noqa: E402

from pcm_lib import topics  # noqa: E402
from pcm_lib.messages import Heartbeat, RobotCommand, RobotOutcome, RobotPose, ValenceMsg, WorldState  # noqa: E402
from services.runtime.bus import open_router, zenoh_config  # noqa: E402
from services.cozmo_gateway.gateway import Gateway  # noqa: E402
from services.cozmo_gateway.geometry import CameraModel, Pose2D  # noqa: E402
from services.cozmo_gateway.localisation import Localiser  # noqa: E402
from services.cozmo_gateway.main import estop  # noqa: E402
from services.cozmo_gateway.markers import MarkerMap  # noqa: E402
from services.cozmo_gateway.robot import PycozmoRobot, valence_colour  # noqa: E402
from services.cozmo_gateway.robots_file import DEFAULT_ARENA, RobotsFileError, load_robots  # noqa: E402
from services.cozmo_gateway.sim import minigray  # noqa: E402
from services.cozmo_gateway.sim.camera import SimCamera  # noqa: E402
from services.cozmo_gateway.sim.fake_robot import FakeCozmo  # noqa: E402
from services.runtime.procs import free_port  # noqa: E402
from services.runtime.recorder import read_messages  # noqa: E402

from test_bus import direct_trajectory, short_scenario  # noqa: E402

ARENA = MarkerMap.from_toml(DEFAULT_ARENA)


@pytest.fixture
def robot():
    """A fake Cozmo near the middle of the arena, and pycozmo's client connected to it."""
    fake = FakeCozmo(ARENA, Pose2D(0.1, -0.05, 0.3), seed=3)
    addr = fake.start()
    link = PycozmoRobot(addr)
    yield fake, link
    link.close()
    fake.stop()


class Beating:
    """Heartbeats to a gateway from a thread, until ``stop()``; remembers the last one."""

    def __init__(self, gateway: Gateway, period: float = 0.03, stop_after: float = 0.15):
        self.gateway, self.period, self.stop_after = gateway, period, stop_after
        self.last = 0.0
        self._on = True
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while self._on:
            self.last = time.monotonic()
            self.gateway.heartbeat(self.stop_after)
            time.sleep(self.period)

    def stop(self) -> float:
        self._on = False
        self._t.join()
        return self.last


def wait_until(predicate, timeout=10.0, step=0.01):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return False


def test_minigray_frames_decode_in_pycozmo_exactly_as_the_jpeg_they_came_from():
    frame = SimCamera().render(ARENA, Pose2D(0.0, 0.0, 0.1), 0.0, np.random.default_rng(1), jpeg_quality=None)
    mini = minigray.encode(frame)
    assert mini[0] == 0 and len(mini) < frame.size / 10  # grey flag; compressed
    restored = pycozmo_camera.minigray_to_jpeg(np.frombuffer(mini, np.uint8), 320, 240)
    via_pycozmo = np.asarray(Image.open(io.BytesIO(bytes(restored))).convert("L"))
    ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 50])
    np.testing.assert_array_equal(via_pycozmo, cv2.imdecode(jpeg, cv2.IMREAD_GRAYSCALE))
    np.testing.assert_array_equal(minigray.decode(mini), via_pycozmo)


def test_pycozmo_client_gets_state_frames_and_drives_the_fake_robot(robot):
    fake, link = robot
    frames = []
    link.on_frame(lambda f, head, odo, origin: frames.append((f, odo, origin)))
    assert wait_until(lambda: len(frames) >= 5, 5.0), "no camera frames reached the client"
    f, _, origin = frames[-1]
    assert f.shape == (240, 320) and f.dtype == np.uint8 and f.std() > 5
    start_true, (start_odo, _) = fake.true_pose(), link.odometry()
    link.drive_wheels(0.05, 0.05)
    time.sleep(1.0)
    link.stop()
    assert wait_until(lambda: fake.record.stopped_since() is not None, 1.0)
    time.sleep(0.1)
    moved_true = math.hypot(fake.true_pose().x - start_true.x, fake.true_pose().y - start_true.y)
    odo, origin2 = link.odometry()
    moved_odo = math.hypot(odo.x - start_odo.x, odo.y - start_odo.y)
    assert 0.04 < moved_true < 0.06
    assert moved_odo == pytest.approx(moved_true, rel=0.05)  # odometry slips by a few percent
    assert origin2 == origin
    assert fake.record.state_sent >= 30 and fake.record.connects == 1
    link.show_valence(0.05)
    assert wait_until(lambda: fake.record.lights, 1.0)
    rgb = valence_colour(0.05)
    assert rgb[1] > 0 and rgb[0] == 0 and fake.record.lights[-1][1][0] != 0
    fake.set(lifted=True)
    assert wait_until(link.picked_up, 1.0)


def test_gateway_localises_and_moves_closed_loop_on_the_fused_pose(robot):
    fake, link = robot
    gw = Gateway(link, Localiser(CameraModel(), ARENA))
    try:
        assert wait_until(lambda: gw.fixes >= 2, 5.0), "no marker fix"
        p, t = gw.pose(), fake.true_pose()
        assert p.source in ("markers", "odometry")
        assert math.hypot(p.pose.x - t.x, p.pose.y - t.y) < 0.03
        beat = Beating(gw)
        for forward, turn in [(0.0, math.radians(40)), (0.06, 0.0), (0.0, -math.radians(40)), (0.06, 0.0)]:
            before = fake.true_pose()
            out = gw.execute(forward, turn)
            after = fake.true_pose()
            assert out.status == "done", out
            dth = math.remainder(after.theta - before.theta, 2 * math.pi)
            assert math.degrees(abs(dth - turn)) < 4.0
            assert math.hypot(after.x - before.x, after.y - before.y) == pytest.approx(forward, abs=0.008)
            # what the gateway reports is where the robot is
            assert math.hypot(out.pose.x - after.x, out.pose.y - after.y) < 0.02
        beat.stop()
    finally:
        gw.close()


def test_silence_stops_the_robot_within_300_ms_and_a_latched_stop_refuses_moves(robot):
    fake, link = robot
    gw = Gateway(link, Localiser(CameraModel(), ARENA))
    try:
        assert wait_until(lambda: gw.fixes >= 1, 5.0)
        latencies = []
        for _ in range(3):
            beat = Beating(gw, stop_after=0.15)
            result = {}
            mover = threading.Thread(target=lambda: result.setdefault("o", gw.execute(0.5, 0.0)))
            mover.start()
            assert wait_until(lambda: gw.moving, 2.0)
            time.sleep(0.3)
            last = beat.stop()
            mover.join(5.0)
            assert wait_until(lambda: fake.record.stopped_since() is not None, 1.0)
            latencies.append(fake.record.stopped_since() - last)
            assert result["o"].status == "failed" and result["o"].reason == "stopped"
        assert max(latencies) < 0.3, latencies
        print("stop latency after the last heartbeat (s):", [round(v, 3) for v in latencies])
        beat = Beating(gw)
        gw.latch_stop("estop")
        out = gw.execute(0.06, 0.0)
        assert (out.status, out.reason) == ("failed", "estop")
        gw.release()
        assert gw.execute(0.0, math.radians(40)).status == "done"
        beat.stop()
    finally:
        gw.close()


def test_a_blocked_robot_and_a_lifted_one_fail_their_move_and_say_why(robot):
    fake, link = robot
    gw = Gateway(link, Localiser(CameraModel(), ARENA))
    try:
        assert wait_until(lambda: gw.fixes >= 1, 5.0)
        beat = Beating(gw)
        fake.set(blocked=True)
        before = fake.true_pose()
        out = gw.execute(0.06, 0.0)
        assert (out.status, out.reason) == ("failed", "blocked")
        assert math.hypot(fake.true_pose().x - before.x, fake.true_pose().y - before.y) < 0.002
        fake.set(blocked=False, lifted=True)
        assert wait_until(link.picked_up, 1.0)
        out = gw.execute(0.0, math.radians(40))
        assert (out.status, out.reason) == ("failed", "lifted")
        beat.stop()
    finally:
        gw.close()


def test_robots_file_errors_name_the_robot_and_field(tmp_path):
    p = tmp_path / "robots.toml"
    p.write_text('[robots.c1]\nbody = "agent1"\nhead_deg = 80\n')
    with pytest.raises(RobotsFileError, match=r"robots\.c1\.head_deg"):
        load_robots(p)
    p.write_text('[robots.c1]\nbody = "agent1"\n[robots.c2]\nbody = "agent1"\n')
    with pytest.raises(RobotsFileError, match="more than one robot"):
        load_robots(p)
    p.write_text('[robots.c1]\nbody = "agent1"\nadress = "x"\n')
    with pytest.raises(RobotsFileError, match=r"robots\.c1\.adress"):
        load_robots(p)


def _gateway_process(tmp_path, endpoint, run_id, robots, address):
    scen = short_scenario(tmp_path, "situation1", 5)
    return subprocess.Popen([sys.executable, "-m", "services.cli", "run", scen, "--service", "gateway",
                             "--agent", "agent1", "--robots", str(robots), "--robot-address",
                             f"{address[0]}:{address[1]}", "--connect", endpoint, "--run-id", run_id,
                             "--out", str(tmp_path / "gw")])


def test_gateway_service_over_zenoh_moves_reports_and_obeys_pcm_estop(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_router(port)
    fake = FakeCozmo(ARENA, Pose2D(0.0, 0.1, -0.4), seed=5)
    addr = fake.start()
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\n')
    run_id = "gw1"
    proc = _gateway_process(tmp_path, endpoint, run_id, robots, addr)
    session = zenoh.open(zenoh_config(connect=endpoint))
    poses, outcomes = [], []
    session.declare_subscriber(topics.robot_pose(run_id, "agent1"),
                               lambda s: poses.append(RobotPose.decode(s.payload.to_bytes())))
    session.declare_subscriber(topics.robot_outcome(run_id, "agent1"),
                               lambda s: outcomes.append(RobotOutcome.decode(s.payload.to_bytes())))
    statuses = []
    session.declare_subscriber(topics.status(run_id, "gateway-agent1"),
                               lambda s: statuses.append(json.loads(s.payload.to_bytes())))
    beating = threading.Event()
    beating.set()

    def beat():
        while beating.is_set():
            session.put(topics.robot_heartbeat(run_id),
                        Heartbeat.make(run_id=run_id, tick=0, sender="world", stop_after_s=0.15).encode())
            time.sleep(0.03)

    def command(move_id, fwd, turn):
        session.put(topics.robot_command(run_id, "agent1"), RobotCommand.make(
            run_id=run_id, tick=0, sender="world", body="agent1", move_id=move_id, forward_m=fwd,
            turn_rad=turn).encode())

    threading.Thread(target=beat, daemon=True).start()
    try:
        assert wait_until(lambda: any(p.position_sigma_m < 0.015 for p in poses), 30.0), "gateway never localised"
        t = fake.true_pose()
        p = [q for q in poses if q.position_sigma_m < 0.015][-1]
        assert math.hypot(p.pose[0] - t.x, p.pose[1] - t.y) < 0.02 and p.sender == "gateway-agent1"
        # the body's expressed valence shows on its backpack lights: red for negative
        session.put(topics.valence(run_id, "agent1"), ValenceMsg.make(
            run_id=run_id, tick=0, sender="agent1", agent="agent1", valence=-0.08).encode())
        assert wait_until(lambda: fake.record.lights, 3.0)
        red = pycozmo_lights.Color(rgb=valence_colour(-0.08)).to_int16()
        assert fake.record.lights[-1][1] == (red,) * 3 and valence_colour(-0.08)[0] > 150
        # bad input is rejected, counted, and changes nothing
        session.put(topics.robot_command(run_id, "agent1"), b"\xff not json")
        session.put(topics.robot_command(run_id, "agent1"), RobotCommand.make(
            run_id=run_id, tick=0, sender="world", body="agent2", move_id=7, forward_m=0.1, turn_rad=0.0).encode())
        session.put(topics.robot_heartbeat(run_id), b'{"schema": "pcm.Heartbeat"}')
        command(1, 0.06, 0.0)
        assert wait_until(lambda: len(outcomes) == 1, 10.0)
        assert outcomes[0].status == "done" and outcomes[0].move_id == 1, outcomes[0]
        # a long move, then the emergency stop (the same function `pcm estop` calls)
        command(2, 0.4, 0.0)
        assert wait_until(lambda: poses[-1].moving, 3.0)
        sent = time.monotonic()
        estop(endpoint, reason="test")
        assert wait_until(lambda: fake.record.stopped_since() is not None, 1.0)
        assert fake.record.stopped_since() - sent < 0.3
        print(f"wheels stopped {1000 * (fake.record.stopped_since() - sent):.0f} ms after estop()")
        assert wait_until(lambda: len(outcomes) == 2, 5.0)
        assert (outcomes[1].status, outcomes[1].reason) == ("failed", "estop"), outcomes[1]
        command(3, 0.0, 0.7)  # latched: refused while the heartbeat goes on
        assert wait_until(lambda: len(outcomes) == 3, 5.0) and outcomes[2].reason == "estop"
        rc = subprocess.run([sys.executable, "-m", "services.cli", "estop", "--connect", endpoint, "--release"],
                            capture_output=True, text=True, timeout=60)
        assert rc.returncode == 0, rc.stderr
        command(4, 0.0, 0.7)
        assert wait_until(lambda: len(outcomes) == 4, 5.0) and outcomes[3].status == "done", outcomes[3]
        # the run's end: the gateway stops and exits
        session.put(topics.world_state(run_id), WorldState.make(run_id=run_id, tick=5, sender="world", poses={},
                                                                 done=True).encode())
        assert proc.wait(20) == 0
        assert wait_until(lambda: statuses and statuses[-1]["state"] == "done", 5.0)
        assert statuses[-1]["rejected"] == {"pcm.RobotCommand": 2, "pcm.Heartbeat": 1}
    finally:
        beating.clear()
        if proc.poll() is None:
            proc.kill()
        session.close()
        router.close()
        fake.stop()


def test_situation1_with_the_subject_on_a_simulated_cozmo_behind_the_gateway(tmp_path):
    scen = short_scenario(tmp_path, "situation1", 12)
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\nseed = 2\n')
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", scen, "--condition", "dp1", "--robots",
                        str(robots), "--out", str(out), "--seed", "0"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and set(summary["processes"]) >= {"robot:agent1", "gateway:agent1", "agent:agent1"}
    msgs = [(sch, json.loads(d)) for _, sch, _, d in read_messages(out / "run.mcap")]
    states = [m for sch, m in msgs if sch == "pcm.WorldState"]
    robot_poses = [m for sch, m in msgs if sch == "pcm.RobotPose"]
    assert {sch for sch, _ in msgs} >= {"pcm.RobotCommand", "pcm.RobotOutcome", "pcm.Heartbeat", "pcm.Stop"}
    assert any(p["source"] == "markers" for p in robot_poses)
    truth = [json.loads(line) for line in (out / "truth-agent1.jsonl").read_text().splitlines()]
    final = states[-1]["poses"]["agent1"]
    # the world's pose of the subject is the robot's measured one, close to where the robot really is,
    # and the gateway's uncertainty says how close
    last = robot_poses[-1]
    err = math.hypot(final[0] - truth[-1]["x"], final[1] - truth[-1]["y"])
    print(f"final pose error {1000 * err:.1f} mm, reported sigma {1000 * last['position_sigma_m']:.1f} mm")
    assert err < 0.04 and err < 4 * last["position_sigma_m"]  # sigma is a 1-sigma radius
    # the subject starts acting when its simulated self does (what it then does depends on the measured
    # poses: which way to turn first is a near-tie that the measured heading decides)
    direct = direct_trajectory(scen, "dp1", 0)
    moves = {m["tick"]: m["move"] for sch, m in msgs if sch == "pcm.Move" and m["agent"] == "agent1"}
    sim_moves = [d["agent1"]["move"] for d in direct]
    print("robot:", [moves.get(t, "stay") for t in range(12)], "\nsimulated:", sim_moves)
    first = min(t for t in range(12) if moves.get(t, "stay") != "stay")
    assert first == min(t for t, m in enumerate(sim_moves) if m != "stay")
    # the robot did what the agent chose: every non-stay move was commanded, and done; composing the
    # commanded moves from the true start lands where the robot truly is, within what the move
    # tolerances allow (2 degrees per turn swings the later path, the treads slip by a few percent)
    commands = [m for sch, m in msgs if sch == "pcm.RobotCommand"]
    outcomes = [m for sch, m in msgs if sch == "pcm.RobotOutcome"]
    # (a forward step the model itself blocks, into a simulated cube, is not sent to the robot)
    acting = {t for t, m in moves.items() if m != "stay"}
    assert 0 < len(commands) == len(outcomes) <= len(acting) and {c["tick"] for c in commands} <= acting
    assert all(o["status"] == "done" for o in outcomes)
    x, y, th = truth[0]["x"], truth[0]["y"], truth[0]["theta"]
    for c in commands:
        th += c["turn_rad"]
        x, y = x + c["forward_m"] * math.cos(th), y + c["forward_m"] * math.sin(th)
    turns = sum(1 for c in commands if c["turn_rad"])
    path = sum(abs(c["forward_m"]) for c in commands)
    bound = path * (math.sin(math.radians(2.0 * turns + 1.0)) + 0.03) + 0.005
    assert math.hypot(truth[-1]["x"] - x, truth[-1]["y"] - y) < bound
    assert abs(math.degrees(math.remainder(truth[-1]["theta"] - th, 2 * math.pi))) < 2.0 * turns + 2.0
    # the simulated other agent is untouched by its partner being a robot
    assert states[-1]["poses"]["agent2"] == pytest.approx(direct[-1]["poses"]["agent2"], abs=1e-9)


def test_pcm_calibrate_takes_its_frames_from_the_robots_camera(tmp_path):
    """`pcm calibrate --robot`: a board waved in front of the (fake) robot's camera of known intrinsics."""
    from services.cozmo_gateway import calibration as C

    true = CameraModel(fx=CameraModel().fx * 1.04, fy=CameraModel().fx * 1.04, cx=166.0, cy=116.0)
    sim = SimCamera(true)
    tex = C.board_image(C.DEFAULT_BOARD, dpi=254, margin_m=0.01)
    size = (tex.shape[1] / 254 * 0.0254, tex.shape[0] / 254 * 0.0254)
    rng_views = np.random.default_rng(11)

    def board_scene(pose, head, rng):  # a person moving the board: a new pose every frame
        tilt, axis = math.radians(rng_views.uniform(10, 40)), rng_views.uniform(0, 2 * math.pi)
        R = cv2.Rodrigues(tilt * np.array([math.cos(axis), math.sin(axis), 0.0]))[0]
        z = rng_views.uniform(0.18, 0.35)
        u, v = rng_views.uniform(0.3, 0.7) * 320, rng_views.uniform(0.3, 0.7) * 240
        anchor = np.array([size[0] / 2, size[1] / 2, 0.0])
        seen = np.array([(u - true.cx) / true.fx * z, (v - true.cy) / true.fy * z, z])
        return sim.render_sheet(tex, size, R, seen - R @ anchor, rng, jpeg_quality=None)

    fake = FakeCozmo(ARENA, Pose2D(0.0, 0.0, 0.0), scene=board_scene)
    host, port = fake.start()
    try:
        out = tmp_path / "camera.toml"
        r = subprocess.run([sys.executable, "-m", "services.cli", "calibrate", "--robot", f"{host}:{port}",
                            "--frames", "20", "--interval", "0.05", "--out", str(out),
                            "--save-frames", str(tmp_path / "frames")],
                           capture_output=True, text=True, timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "frame 20/20" in r.stdout and len(list((tmp_path / "frames").glob("*.png"))) == 20
        cam = C.load_camera(out)
        assert cam.fx == pytest.approx(true.fx, rel=0.015) and cam.fy == pytest.approx(true.fy, rel=0.015)
        assert abs(cam.cx - true.cx) < 3.0 and abs(cam.cy - true.cy) < 3.0
    finally:
        fake.stop()


def test_pcm_replay_drives_a_robot_through_a_recorded_run_at_the_asked_pace(tmp_path):
    scen = short_scenario(tmp_path, "situation1", 14)
    rec = tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", scen, "--condition", "dp3", "--transport",
                        "inproc", "--clock", "realtime", "--period", "0.2", "--out", str(rec)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    robots = tmp_path / "robots.toml"
    robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\n')
    out = tmp_path / "replay"
    r = subprocess.run([sys.executable, "-m", "services.cli", "replay", str(rec / "run.mcap"), "--robots", str(robots),
                        "--speed", "0.5", "--pause", "0.1", "--out", str(out)], capture_output=True, text=True,
                       timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    report = json.loads((out / "replay.json").read_text())
    recorded = [json.loads(d) for _, sch, _, d in read_messages(rec / "run.mcap") if sch == "pcm.WorldState"]
    assert len(report["ticks"]) == len(recorded) - 1
    # pace: the recording's 0.2 s ticks at half speed, plus the pause, at the least
    assert all(t["seconds"] >= 0.2 / 0.5 + 0.1 - 0.02 for t in report["ticks"])
    moved = [t for t in report["ticks"] if t["agent1"]["status"] == "done"]
    assert len(moved) >= 3 and all(t["agent1"]["error_m"] < 0.03 for t in report["ticks"])
    # where the robot truly ends is where the recorded run ended
    truth = [json.loads(line) for line in (out / "truth-agent1.jsonl").read_text().splitlines()]
    end = recorded[-1]["poses"]["agent1"]
    start = recorded[0]["poses"]["agent1"]
    assert math.hypot(end[0] - start[0], end[1] - start[1]) > 0.1  # the recorded subject did travel
    assert math.hypot(truth[-1]["x"] - end[0], truth[-1]["y"] - end[1]) < 0.025
    assert abs(math.degrees(math.remainder(truth[-1]["theta"] - end[2], 2 * math.pi))) < 4.0
