"""What the simulated Cozmo says to an engine over pycozmo's protocol, and what it does with what it is told.

As pycozmo's client expects it:
- a RESET frame from the engine -> ``Connect``, then ``HardwareInfo`` and
  ``FirmwareSignature``, in sequence; ``Enable`` -> ``BodyInfo``; ``SyncTime``
  starts ``RobotState`` at 30 Hz; ``EnableCamera`` starts the image stream;
- commands (``DriveWheels``, ``StopAllMotors``, ``SetHeadAngle``, ``SetOrigin``,
  backpack lights) arrive in sequence and are acknowledged in every frame sent;
- events (robot state, image chunks) go out of band (the framing, sequence
  numbers and resends: ``link.EngineLink``); images in the robot's own
  encoding (``minigray``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field

from ..geometry import Pose2D
from . import minigray
from .hardware import SimHardware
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


class RobotProtocol:
    """The robot's side of one engine's session over ``link``, on ``hardware``; ``record``: what it was told."""

    def __init__(self, link: EngineLink, hardware: SimHardware):
        self.link, self.hardware = link, hardware
        self.session = Session()
        self.record = Recorded()

    def connected(self, engine: tuple[str, int]) -> None:
        """An engine sent RESET: a new session, and the robot introduces itself."""
        self.session = Session()
        self.record.connects += 1
        self.link.send_reliable([pe.Connect(), pe.HardwareInfo(serial_number_head=0xFA4E0001),
                                 pe.FirmwareSignature(signature=json.dumps(FIRMWARE))])

    def handle(self, pkt) -> None:
        """One packet of the engine, in sequence."""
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
            self.hardware.reset_odometry()
        elif isinstance(pkt, pe.DriveWheels):
            self._set_wheels(now, pkt.lwheel_speed_mmps / 1000.0, pkt.rwheel_speed_mmps / 1000.0)
        elif isinstance(pkt, pe.StopAllMotors):
            self._set_wheels(now, 0.0, 0.0)
        elif isinstance(pkt, pe.SetHeadAngle):
            self.hardware.set_head_angle(pkt.angle_rad)
        elif isinstance(pkt, pe.EnableCamera):
            self.session.streaming_camera = pkt.image_send_mode != pe.ImageSendMode.Off
        elif isinstance(pkt, pe.LightStateCenter):
            self.record.lights.append((now, tuple(int(s.on_color) for s in pkt.states)))

    def _set_wheels(self, now: float, left: float, right: float) -> None:
        self.hardware.drive_wheels(left, right)
        self.record.wheels.append((now, left, right))

    def send_state(self, now: float) -> None:
        odo, head, lifted, wheels = self.hardware.sensors()
        self.link.send_oob([robot_state(self.session, now, odo, head, lifted, wheels)])
        self.record.state_sent += 1

    def send_image(self, now: float) -> None:
        frame = self.hardware.frame()
        self.session.image_id = (self.session.image_id + 1) % 2**32
        for chunk in image_chunks(minigray.encode(frame), self.session.image_id, self.session.stamp_ms(now)):
            self.link.send_oob([chunk])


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
