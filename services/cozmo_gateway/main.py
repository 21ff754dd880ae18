"""The gateway's process and the emergency stop.

``gateway_service`` opens one robot (the pycozmo driver, its localiser and its
camera model) and puts it on the bus; ``node.serve`` runs it, in a launched
run (``pcm run --service gateway``) or alone (``python -m
services.cozmo_gateway``, which ``pcm replay`` starts).  ``estop`` is ``pcm
estop``: a stop (or its release) that every gateway on the router obeys.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

from pcm_lib import topics
from pcm_lib.messages import Stop

from ..runtime.bus import Bus, BusError, ZenohBus, connection_args, zenoh_config
from ..runtime.node import serve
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


def gateway_service(bus: Bus, run_id: str, robot: RobotDef, address: str,
                    until_world_done: bool = True) -> GatewayService:
    """The gateway of ``robot`` (reached at ``address``, HOST:PORT) on ``bus``: it has connected to the robot."""
    from .robot import parse_address

    return GatewayService(bus, run_id, robot.body, open_gateway(robot, parse_address(address)), robot.pose_hz,
                          until_world_done)


def estop(connect: str, reason: str = "pcm estop", release: bool = False,
          user: str | None = None, password: str | None = None) -> None:
    """Publish an emergency stop (or its release) that every gateway on this router obeys."""
    msg = Stop.make(run_id="estop", tick=-1, sender="estop", reason=reason, release=release)
    with ZenohBus(zenoh_config(connect=connect, user=user, password=password)) as bus:
        # a few copies over 100 ms: a subscriber that was just joining still gets one
        for _ in range(3):
            bus.publish(topics.ESTOP, msg.encode())
            time.sleep(0.05)


def main(argv: list[str] | None = None) -> int:
    """``python -m services.cozmo_gateway``: one robot's gateway, outside a launched run (replay)."""
    import argparse

    from .robots_file import RobotsFileError, load_robots

    ap = argparse.ArgumentParser(prog="pcm-gateway", description="one robot's gateway on a Zenoh router")
    ap.add_argument("--robots", required=True)
    ap.add_argument("--robot", required=True, help="robot name in the robots file")
    ap.add_argument("--run-id", required=True)
    connection_args(ap, required=True)  # --user defaults to the file's one line, or gateway-<body>
    ap.add_argument("--robot-address", help="HOST:PORT instead of the file's")
    ap.add_argument("--until-world-done", action="store_true", help="end with the world's final state")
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
    from ..runtime.security import CredentialsError, client_credentials

    async def go(client: dict) -> int:
        with ZenohBus(zenoh_config(connect=args.connect, **client)) as bus:
            return await serve(gateway_service(bus, args.run_id, robot, args.robot_address or robot.address,
                                               until_world_done=args.until_world_done))

    try:
        return asyncio.run(go(client_credentials(args.user, args.credentials, topics.gateway(robot.body))))
    except (CredentialsError, BusError) as exc:
        print(f"error: {exc}")
        return 2
