"""The gateway process (``python -m services.cozmo_gateway``, or ``pcm run --service gateway``) and the emergency stop (``pcm estop``)."""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import threading

from pcm_lib import topics
from pcm_lib.messages import Stop

from ..runtime.bus import BusError, ZenohBus, open_session, zenoh_config
from ..runtime.node import STOP_GRACE_S
from .gateway import Gateway
from .geometry import CameraModel
from .localisation import Localiser
from .markers import MarkerMap
from .robots_file import RobotDef
from .service import GatewayService

log = logging.getLogger("pcm.gateway")


def camera_model(robot: RobotDef) -> CameraModel:
    """The robot's calibrated intrinsics, or Cozmo's nominal ones."""
    if robot.camera is None:
        return CameraModel()
    from .calibration import load_camera

    return load_camera(robot.camera)


def open_gateway(robot: RobotDef, address: tuple[str, int]) -> Gateway:
    from .robot import PycozmoRobot  # pycozmo: the 'cozmo' extra

    link = PycozmoRobot(address, head_angle_rad=math.radians(robot.head_deg))
    return Gateway(link, Localiser(camera_model(robot), MarkerMap.from_toml(robot.marker_map)))


async def serve_gateway(robot: RobotDef, run_id: str, connect: str, address: tuple[str, int],
                        user: str | None = None, password: str | None = None, until_world_done: bool = True) -> int:
    loop = asyncio.get_running_loop()
    gateway = await asyncio.to_thread(open_gateway, robot, address)
    bus = ZenohBus(zenoh_config(connect=connect, user=user, password=password), loop)
    service = GatewayService(bus, run_id, robot.body, gateway, robot.pose_hz, until_world_done)
    task = asyncio.ensure_future(service.run())

    def stop() -> None:
        task.cancel()  # stops the wheels, lets go of the robot
        hard = threading.Timer(STOP_GRACE_S, os._exit, (143,))
        hard.daemon = True
        hard.start()

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop)
    try:
        await task
        return 0
    except asyncio.CancelledError:
        return 143
    finally:
        gateway.close()
        await asyncio.to_thread(gateway.robot.close)
        bus.close()


def estop(connect: str, reason: str = "pcm estop", release: bool = False,
          user: str | None = None, password: str | None = None) -> None:
    """Publish an emergency stop (or its release) that every gateway on this router obeys."""
    import time

    session = open_session(zenoh_config(connect=connect, user=user, password=password))
    try:
        msg = Stop.make(run_id="estop", tick=-1, sender="estop", reason=reason, release=release)
        # a few copies over 100 ms: a subscriber that was just joining still gets one
        for _ in range(3):
            session.put(topics.ESTOP, msg.encode())
            time.sleep(0.05)
    finally:
        session.close()


def main(argv: list[str] | None = None) -> int:
    """``python -m services.cozmo_gateway``: one robot's gateway, outside a launched run (replay)."""
    import argparse

    from .robot import parse_address
    from .robots_file import RobotsFileError, load_robots

    ap = argparse.ArgumentParser(prog="pcm-gateway", description="one robot's gateway on a Zenoh router")
    ap.add_argument("--robots", required=True)
    ap.add_argument("--robot", required=True, help="robot name in the robots file")
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--robot-address", help="HOST:PORT instead of the file's")
    ap.add_argument("--until-world-done", action="store_true", help="end with the world's final state")
    ap.add_argument("--user", help="Zenoh user (default: the file's, or gateway-<body>)")
    ap.add_argument("--credentials", metavar="FILE", help="0600 file of user:password lines")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        robots = load_robots(args.robots)
    except RobotsFileError as exc:
        print(f"error: {exc}")
        return 2
    if args.robot not in robots:
        print(f"error: no robot {args.robot!r} in {args.robots} ({', '.join(robots)})")
        return 2
    robot = robots[args.robot]
    address = parse_address(args.robot_address or robot.address)
    from ..runtime.security import CredentialsError, client_credentials

    try:
        client = client_credentials(args.user, args.credentials, topics.gateway(robot.body))
        return asyncio.run(serve_gateway(robot, args.run_id, args.connect, address, client["user"], client["password"],
                                         until_world_done=args.until_world_done))
    except (CredentialsError, BusError) as exc:
        print(f"error: {exc}")
        return 2
