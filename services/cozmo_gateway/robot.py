"""The gateway's driver of one robot, through pycozmo (the ``pcm[cozmo]`` extra).

pycozmo's client runs its own threads; this adapter gives the gateway what it
needs in its units (metres, radians, m/s): the odometry pose and its origin id
(pycozmo resets the origin at start and when the robot is put down), the head
angle, the picked-up flag, greyscale camera frames, wheel and head commands,
and the expressed valence on the backpack lights.

Valence on the robot: the three centre backpack lights, green for a positive
valence, red for a negative one, brightness |v| / ``valence_full_scale``
(default 0.1: the model's valences stay below about 0.1, docs/model.md).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from .geometry import Pose2D

try:
    import pycozmo
    from pycozmo import lights as _lights
    from pycozmo import protocol_encoder as _pe
except ImportError as exc:  # pragma: no cover - the 'cozmo' extra
    raise ImportError("driving a Cozmo needs pycozmo: pip install 'pcm[cozmo]'") from exc

FrameHandler = Callable[[np.ndarray, float, Pose2D, int], None]  # frame, head angle, odometry, origin id


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' (Cozmo's own access point is 172.31.1.1:5551)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"robot address {text!r}: expected HOST:PORT, e.g. 172.31.1.1:5551")
    return host, int(port)


def valence_colour(valence: float, full_scale: float = 0.1) -> tuple[int, int, int]:
    """RGB of the backpack lights for a valence: green up, red down."""
    level = max(0.0, min(1.0, abs(valence) / full_scale))
    v = int(round(255 * level))
    return (0, v, 0) if valence >= 0 else (v, 0, 0)


class PycozmoRobot:
    """One connected robot."""

    def __init__(self, address: tuple[str, int], head_angle_rad: float = 0.0, connect_timeout_s: float = 15.0,
                 valence_full_scale: float = 0.1):
        logging.getLogger("pycozmo").setLevel(logging.WARNING)
        for name in ("pycozmo.general", "pycozmo.protocol", "pycozmo.robot", "pycozmo.animation"):
            logging.getLogger(name).setLevel(logging.WARNING)
        self.address = address
        self.head_angle_rad = head_angle_rad
        self.valence_full_scale = valence_full_scale
        self._handlers: list[FrameHandler] = []
        self._lock = threading.Lock()
        self.cli = pycozmo.Client(robot_addr=address, enable_animations=False, enable_procedural_face=False)
        self.cli.start()
        try:
            self._connect(connect_timeout_s)
        except Exception:
            self.cli.stop()
            raise
        self._states: deque[tuple[int, Pose2D, int]] = deque(maxlen=90)  # (robot ms, odometry, origin)
        self.cli.add_handler(_pe.RobotState, self._on_state)
        self.cli.add_handler(pycozmo.event.EvtNewRawCameraImage, self._on_image)
        self.cli.enable_camera(enable=True, color=False)
        self.set_head_angle(head_angle_rad)

    def _connect(self, timeout_s: float) -> None:
        """pycozmo sends its RESET once: repeat it until the robot answers (it may still be booting)."""
        import time

        end = time.monotonic() + timeout_s
        while True:
            self.cli.connect()
            try:
                self.cli.wait_for_robot(timeout=min(1.0, max(0.1, end - time.monotonic())))
                return
            except pycozmo.exception.ConnectionTimeout:
                if time.monotonic() >= end:
                    raise pycozmo.exception.ConnectionTimeout(
                        f"no Cozmo answered at {self.address[0]}:{self.address[1]} within {timeout_s:.0f} s") from None

    # -- what the robot says -----------------------------------------------------------------
    def odometry(self) -> tuple[Pose2D, int]:
        p = self.cli.pose
        return Pose2D(p.position.x / 1000.0, p.position.y / 1000.0, p.rotation.angle_z.radians), int(p.origin_id)

    def head_angle(self) -> float:
        return float(self.cli.head_angle.radians)

    def picked_up(self) -> bool:
        return bool(self.cli.robot_picked_up)

    def on_frame(self, handler: FrameHandler) -> None:
        with self._lock:
            self._handlers.append(handler)

    def _on_state(self, cli, pkt) -> None:
        pose = Pose2D(pkt.pose_x / 1000.0, pkt.pose_y / 1000.0, pkt.pose_angle_rad)
        with self._lock:
            self._states.append((int(pkt.timestamp), pose, int(pkt.pose_origin_id)))

    def odometry_at(self, stamp_ms: int) -> tuple[Pose2D, int] | None:
        """The odometry when the robot's clock read ``stamp_ms`` (a frame's capture), interpolated."""
        with self._lock:
            states = list(self._states)
        for (t0, p0, o0), (t1, p1, o1) in zip(states, states[1:]):
            if t0 <= stamp_ms <= t1 and o0 == o1:
                a = (stamp_ms - t0) / (t1 - t0) if t1 > t0 else 0.0
                dth = math.remainder(p1.theta - p0.theta, 2 * math.pi)
                return Pose2D(p0.x + a * (p1.x - p0.x), p0.y + a * (p1.y - p0.y), p0.theta + a * dth), o0
        return None

    def _on_image(self, cli, image) -> None:
        frame = np.asarray(image.convert("L"))
        # a frame arrives some tens of ms after its capture: pair it with the odometry of that instant
        at = self.odometry_at(int(self.cli.last_image_timestamp or 0))
        odo, origin = at if at is not None else self.odometry()
        with self._lock:
            handlers = list(self._handlers)
        for h in handlers:
            h(frame, self.head_angle(), odo, origin)

    # -- what the gateway says ---------------------------------------------------------------
    def drive_wheels(self, left_mps: float, right_mps: float) -> None:
        self.cli.drive_wheels(left_mps * 1000.0, right_mps * 1000.0)

    def stop(self) -> None:
        self.cli.stop_all_motors()

    def set_head_angle(self, angle_rad: float) -> None:
        self.head_angle_rad = angle_rad
        self.cli.set_head_angle(angle_rad)

    def show_valence(self, valence: float) -> None:
        r, g, b = valence_colour(valence, self.valence_full_scale)
        colour = _lights.Color(rgb=(r, g, b)).to_int16()
        light = _pe.LightState(on_color=colour, off_color=colour)
        self.cli.set_center_backpack_lights(light)

    def close(self) -> None:
        try:
            self.stop()
            self.cli.disconnect()
        finally:
            self.cli.stop()
