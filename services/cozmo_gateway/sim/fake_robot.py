"""A Cozmo on loopback: the robot's side of pycozmo's UDP protocol over a simulated body.

So the real ``pycozmo.Client`` and the gateway's adapter run end to end without
a robot.  The body is ``drive.SimulatedCozmo`` (slipping odometry, a head); the
camera is ``camera.SimCamera`` over a marker map, streamed as image chunks in
the robot's own encoding (``minigray``).

What the robot does, as pycozmo's client expects it:
- a RESET frame from the engine -> ``Connect``, then ``HardwareInfo`` and
  ``FirmwareSignature``, in sequence; ``Enable`` -> ``BodyInfo``; ``SyncTime``
  starts ``RobotState`` at 30 Hz; ``EnableCamera`` starts the image stream;
- commands (``DriveWheels``, ``StopAllMotors``, ``SetHeadAngle``, ``SetOrigin``,
  backpack lights) arrive in sequence and are acknowledged in every frame sent;
- events (robot state, image chunks) and ping replies go OUT OF BAND: a frame
  whose packets take no sequence number.  pycozmo's own ``Connection(server=True)``
  puts them in its reliable window instead, and its client then rejects them
  (the framing, sequence numbers and resends: ``link.EngineLink``).
"""

from __future__ import annotations

import argparse
import json
import math
import select
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import Pose2D
from ..markers import MarkerMap
from . import minigray
from .camera import SimCamera
from .drive import SimulatedCozmo
from .link import EngineLink

try:
    from pycozmo import protocol_encoder as pe
    from pycozmo.robot import RobotStatusFlag
except ImportError as exc:  # pragma: no cover - the 'cozmo' extra
    raise ImportError("the fake Cozmo speaks pycozmo's protocol: pip install 'pcm[cozmo]'") from exc

CHUNK_BYTES = 1000  # image data per ImageChunk: a frame stays under the robot's 1037-byte payload
FIRMWARE = {"version": 2381, "git-rev": "fake", "date": "fake", "time": "fake", "build": "DEVELOPMENT"}


@dataclass
class Recorded:
    """What the fake robot was told, with its own clock (``time.monotonic``), for tests."""

    wheels: list[tuple[float, float, float]] = field(default_factory=list)  # (t, left m/s, right m/s)
    lights: list[tuple[float, tuple[int, ...]]] = field(default_factory=list)  # (t, centre light colours)
    connects: int = 0
    state_sent: int = 0
    images_sent: int = 0

    def stopped_since(self) -> float | None:
        """When the wheels were last set to zero and stayed there; None while they turn."""
        if not self.wheels or self.wheels[-1][1:] != (0.0, 0.0):
            return None
        t = self.wheels[-1][0]
        for w in reversed(self.wheels):
            if w[1:] != (0.0, 0.0):
                break
            t = w[0]
        return t


@dataclass
class Session:
    """What the robot keeps of one connection: what it streams, its pose origin, its clock's zero."""

    streaming_state: bool = False
    streaming_camera: bool = False
    body_info_sent: bool = False
    origin: tuple[int, int] = (0, 1)  # pose_frame_id, pose_origin_id
    image_id: int = 0
    t0: float = field(default_factory=time.monotonic)

    def stamp_ms(self, now: float) -> int:
        """The robot's clock (milliseconds since the connection, wrapped to 32 bits)."""
        return int((now - self.t0) * 1000) % 2**32


class FakeCozmo:
    """The robot: ``start()`` binds a loopback UDP port and runs the protocol and physics in a thread.

    Its parts: ``body`` (the simulated drive and head, under ``lock``), ``link`` (pycozmo's
    frames with the engine), ``session`` (the connection's streams and origin), ``camera``
    (what it sees), ``record`` (what it was told).
    """

    def __init__(self, marker_map: MarkerMap, pose: Pose2D, seed: int = 0, host: str = "127.0.0.1",
                 port: int = 0, state_hz: float = 30.0, camera_fps: float = 15.0, physics_hz: float = 200.0,
                 truth_log: Path | None = None, slip_bias: tuple[float, float] = (0.02, -0.015),
                 scene=None):
        """``scene(pose, head_angle, rng) -> uint8 frame`` replaces the marker map's rendering
        (say, a calibration board held in front of the camera)."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC0]))
        self.body = SimulatedCozmo(pose=Pose2D(*pose), rng=rng, slip_bias=slip_bias, gyro=True)
        self.map = marker_map
        self.camera = SimCamera()
        self.scene = scene
        self._cam_rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA]))
        self.link = EngineLink(host, port)
        self.session = Session()
        self.state_dt, self.image_dt, self.physics_dt = 1.0 / state_hz, 1.0 / camera_fps, 1.0 / physics_hz
        self.truth_log = truth_log
        self.record = Recorded()
        self.lock = threading.Lock()  # body state, shared with a test
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def addr(self) -> tuple[str, int]:
        return self.link.addr

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> tuple[str, int]:
        addr = self.link.open()
        self._thread = threading.Thread(target=self._run, name="fake-cozmo", daemon=True)
        self._thread.start()
        return addr

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.link.close()

    def true_pose(self) -> Pose2D:
        with self.lock:
            return self.body.pose

    def set(self, **state) -> None:
        """Change the body from a test: ``lifted=True``, ``blocked=True``, ``pose=Pose2D(...)``."""
        with self.lock:
            for k, v in state.items():
                setattr(self.body, k, v)

    # -- the loop --------------------------------------------------------------------------
    def _run(self) -> None:
        last = time.monotonic()
        next_state = next_image = last
        log = self.truth_log.open("a", buffering=1) if self.truth_log else None
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self.link.sock], [], [], self.physics_dt)
                if ready:
                    self.link.drain(self._connected, self._handle)
                now = time.monotonic()
                with self.lock:
                    while now - last >= self.physics_dt:
                        self.body.step(self.physics_dt)
                        last += self.physics_dt
                if self.link.engine is None:
                    continue
                self.link.resend_if_due(now)
                if self.session.streaming_state and now >= next_state:
                    next_state = max(next_state + self.state_dt, now - self.state_dt)
                    self._send_state(now)
                    if log is not None:
                        p = self.true_pose()
                        log.write(json.dumps({"t": now, "x": p.x, "y": p.y, "theta": p.theta}) + "\n")
                if self.session.streaming_camera and now >= next_image:
                    next_image = max(next_image + self.image_dt, now - self.image_dt)
                    self._send_image(now)
        finally:
            if log is not None:
                log.close()

    def _connected(self, engine: tuple[str, int]) -> None:
        """An engine sent RESET: a new session, and the robot introduces itself."""
        self.session = Session()
        self.record.connects += 1
        self.link.send_reliable([pe.Connect(), pe.HardwareInfo(serial_number_head=0xFA4E0001),
                                 pe.FirmwareSignature(signature=json.dumps(FIRMWARE))])

    # -- commands --------------------------------------------------------------------------
    def _handle(self, pkt) -> None:
        now = time.monotonic()
        if isinstance(pkt, pe.Disconnect):
            self._set_wheels(now, 0.0, 0.0)
            self.link.reset()
            self.session = Session()
        elif isinstance(pkt, pe.Enable):
            if not self.session.body_info_sent:
                self.session.body_info_sent = True
                self.link.send_reliable([pe.BodyInfo(serial_number=0x0FA4E001, body_hw_version=5, body_color=1)])
        elif isinstance(pkt, pe.SyncTime):
            self.session.streaming_state = True
        elif isinstance(pkt, pe.SetOrigin):
            self.session.origin = (pkt.pose_frame_id, pkt.pose_origin_id)
            with self.lock:
                self.body.reset_odometry()
        elif isinstance(pkt, pe.DriveWheels):
            self._set_wheels(now, pkt.lwheel_speed_mmps / 1000.0, pkt.rwheel_speed_mmps / 1000.0)
        elif isinstance(pkt, pe.StopAllMotors):
            self._set_wheels(now, 0.0, 0.0)
        elif isinstance(pkt, pe.SetHeadAngle):
            with self.lock:
                self.body.set_head_angle(pkt.angle_rad)
        elif isinstance(pkt, pe.EnableCamera):
            self.session.streaming_camera = pkt.image_send_mode != pe.ImageSendMode.Off
        elif isinstance(pkt, pe.LightStateCenter):
            self.record.lights.append((now, tuple(int(s.on_color) for s in pkt.states)))

    def _set_wheels(self, now: float, left: float, right: float) -> None:
        with self.lock:
            self.body.drive_wheels(left, right)
        self.record.wheels.append((now, left, right))

    # -- events ----------------------------------------------------------------------------
    def _send_state(self, now: float) -> None:
        with self.lock:
            b = self.body
            odo, head, lifted = b.odometry, b.head_angle, b.lifted
            wheels = b._wheels
        self.link.send_oob([robot_state(self.session, now, odo, head, lifted, wheels)])
        self.record.state_sent += 1

    def _send_image(self, now: float) -> None:
        with self.lock:
            pose, head = self.body.pose, self.body.head_angle
        if self.scene is not None:
            frame = self.scene(pose, head, self._cam_rng)
        else:
            frame = self.camera.render(self.map, pose, head, self._cam_rng, jpeg_quality=None)
        self.session.image_id = (self.session.image_id + 1) % 2**32
        for chunk in image_chunks(minigray.encode(frame), self.session.image_id, self.session.stamp_ms(now)):
            self.link.send_oob([chunk])
        self.record.images_sent += 1


def robot_state(session: Session, now: float, odo: Pose2D, head: float, lifted: bool,
                wheels: tuple[float, float]):
    """The robot's ``RobotState`` packet: odometry in mm, wheel speeds in mm/s, the moving and picked-up flags."""
    wl, wr = wheels
    status = (RobotStatusFlag.IS_MOVING if (wl or wr) else 0) | (RobotStatusFlag.IS_PICKED_UP if lifted else 0)
    return pe.RobotState(
        timestamp=session.stamp_ms(now), pose_frame_id=session.origin[0],
        pose_origin_id=session.origin[1], pose_x=odo.x * 1000.0, pose_y=odo.y * 1000.0, pose_z=0.0,
        pose_angle_rad=math.atan2(math.sin(odo.theta), math.cos(odo.theta)), pose_pitch_rad=0.0,
        lwheel_speed_mmps=wl * 1000.0, rwheel_speed_mmps=wr * 1000.0, head_angle_rad=head,
        lift_height_mm=32.0, accel_z=9810.0, battery_voltage=4.0, status=status, cliff_data_raw=(200,) * 4)


def image_chunks(data: bytes, image_id: int, stamp_ms: int) -> list:
    """One encoded frame as ``ImageChunk`` packets of at most ``CHUNK_BYTES`` each."""
    chunks = [data[i: i + CHUNK_BYTES] for i in range(0, len(data), CHUNK_BYTES)]
    return [pe.ImageChunk(frame_timestamp=stamp_ms, image_id=image_id, image_encoding=pe.ImageEncoding.JPEGMinimizedGray,
                          image_resolution=pe.ImageResolution.QVGA, image_chunk_count=len(chunks), chunk_id=k, data=chunk)
            for k, chunk in enumerate(chunks)]


def main(argv: list[str] | None = None) -> int:
    """``python -m services.cozmo_gateway.sim.fake_robot --map MAP --pose X,Y,THETA_DEG --port P``."""
    ap = argparse.ArgumentParser(prog="fake-cozmo", description=__doc__.splitlines()[0])
    ap.add_argument("--map", required=True, help="marker map TOML the camera sees")
    ap.add_argument("--pose", default="0,0,0", help="true start pose x_m,y_m,heading_deg")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=5551)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--truth-log", type=Path, help="append the true pose (JSON lines, 30 Hz) to this file")
    args = ap.parse_args(argv)
    x, y, h = (float(v) for v in args.pose.split(","))
    robot = FakeCozmo(MarkerMap.from_toml(args.map), Pose2D(x, y, math.radians(h)), seed=args.seed,
                      host=args.host, port=args.port, truth_log=args.truth_log)
    host, port = robot.start()
    print(f"fake cozmo on udp/{host}:{port}", flush=True)
    import signal

    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    robot.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def launch_argv(robot, pose, truth_log: Path, free_port) -> tuple[list[str], str]:
    """(argv, HOST:PORT) to run a fake robot for a robots-file entry at ``pose`` (x, y, theta rad)."""
    import sys

    host, _, port = robot.address.rpartition(":")
    port = int(port) or free_port()
    x, y, th = (float(v) for v in pose)
    argv = [sys.executable, "-m", "services.cozmo_gateway.sim.fake_robot", "--map", str(robot.marker_map),
            f"--pose={x!r},{y!r},{math.degrees(th)!r}", "--host", host, "--port", str(port),
            "--seed", str(robot.seed), "--truth-log", str(truth_log)]
    return argv, f"{host}:{port}"
