"""A Cozmo on loopback: the robot's side of pycozmo's UDP protocol over a simulated body.

So the real ``pycozmo.Client`` and the gateway's adapter run end to end without
a robot.  Its parts: the hardware (``hardware.SimHardware``: the simulated
drive and head, slipping odometry, the camera over a marker map), the link
(``link.EngineLink``: pycozmo's frames, sequence numbers, acknowledgements and
resends) and what the robot says and does over it (``protocol.RobotProtocol``).
This module runs them in one thread: the engine's packets as they come, the
physics in fixed steps, the robot's state and camera streams at their rates.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import threading
import time
from pathlib import Path

from ..geometry import Pose2D
from ..markers import MarkerMap
from .hardware import SimHardware
from .link import EngineLink
from .protocol import RobotProtocol


class FakeCozmo:
    """The robot: ``start()`` binds a loopback UDP port and runs the protocol and physics in a thread.

    ``record``: what it was told (``protocol.Recorded``); ``true_pose`` and ``set``: its body, for a test.
    """

    def __init__(self, marker_map: MarkerMap, pose: Pose2D, seed: int = 0, host: str = "127.0.0.1",
                 port: int = 0, state_hz: float = 30.0, camera_fps: float = 15.0, physics_hz: float = 200.0,
                 truth_log: Path | None = None, slip_bias: tuple[float, float] = (0.02, -0.015),
                 scene=None):
        """``scene(pose, head_angle, rng) -> uint8 frame`` replaces the marker map's rendering
        (say, a calibration board held in front of the camera)."""
        self.hardware = SimHardware(marker_map, pose, seed, physics_hz, slip_bias, scene)
        self.link = EngineLink(host, port)
        self.protocol = RobotProtocol(self.link, self.hardware)
        self.record = self.protocol.record
        self.state_dt, self.image_dt = 1.0 / state_hz, 1.0 / camera_fps
        self.truth_log = truth_log
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def addr(self) -> tuple[str, int]:
        return self.link.addr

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
        return self.hardware.true_pose()

    def set(self, **state) -> None:
        """Change the body from a test: ``lifted=True``, ``blocked=True``, ``pose=Pose2D(...)``."""
        self.hardware.set(**state)

    def _run(self) -> None:
        last = time.monotonic()
        self.hardware.start(last)
        next_state = next_image = last
        proto = self.protocol
        log = self.truth_log.open("a", buffering=1) if self.truth_log else None
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self.link.sock], [], [], self.hardware.physics_dt)
                if ready:
                    self.link.drain(proto.connected, proto.handle)
                now = time.monotonic()
                self.hardware.advance(now)
                if self.link.engine is None:
                    continue
                self.link.resend_if_due(now)
                if proto.session.streaming_state and now >= next_state:
                    next_state = max(next_state + self.state_dt, now - self.state_dt)
                    proto.send_state(now)
                    if log is not None:
                        p = self.true_pose()
                        log.write(json.dumps({"t": now, "x": p.x, "y": p.y, "theta": p.theta}) + "\n")
                if proto.session.streaming_camera and now >= next_image:
                    next_image = max(next_image + self.image_dt, now - self.image_dt)
                    proto.send_image(now)
        finally:
            if log is not None:
                log.close()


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
