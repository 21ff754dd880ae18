"""The gateway on the bus: one robot's commands, outcomes, poses, valence and stops.

Listens to its body's ``RobotCommand`` and valence, the run's heartbeat and
stop, and the run-independent emergency stop; publishes the measured pose at
``pose_hz`` and one ``RobotOutcome`` per command.  Moves run one after the
other, each in a worker thread (``Gateway.execute``).  The service ends when
the world publishes its final state (a launched run) or when it is stopped
(SIGTERM, ``node.serve``), latching a stop of the wheels either way;
``close`` lets go of the robot.
"""

from __future__ import annotations

import asyncio
import math

from pcm_lib import topics
from pcm_lib.messages import Heartbeat, MessageError, RobotCommand, RobotOutcome, RobotPose, Stop, ValenceMsg, WorldState

from ..runtime.base import Service
from ..runtime.bus import Bus
from .gateway import Gateway


class GatewayService(Service):
    def __init__(self, bus: Bus, run_id: str, body: str, gateway: Gateway, pose_hz: float = 10.0,
                 until_world_done: bool = True):
        super().__init__(bus, run_id, topics.gateway(body))
        self.body = body
        self.gateway = gateway
        self.pose_hz = pose_hz
        self.until_world_done = until_world_done
        self.commands: asyncio.Queue[RobotCommand] = asyncio.Queue()
        self.done = asyncio.Event()
        self.outcomes = 0
        self._last_id = -1
        self._closed = False

    # -- handlers (on the loop) ---------------------------------------------------------------
    def _on_command(self, key: str, msg: RobotCommand) -> None:
        if msg.body != self.body:
            self.reject(RobotCommand.SCHEMA, f"command on {key} is for body {msg.body!r}")
            return
        if msg.move_id <= self._last_id:
            self.reject(RobotCommand.SCHEMA, f"move {msg.move_id} is not after {self._last_id} (a replay?)")
            return
        self._last_id = msg.move_id
        self.commands.put_nowait(msg)

    def _on_heartbeat(self, key: str, msg: Heartbeat) -> None:
        self.gateway.heartbeat(msg.stop_after_s)

    def _on_stop(self, key: str, msg: Stop, reason: str | None = None) -> None:
        if msg.release:
            self.gateway.release()
        else:
            self.gateway.latch_stop(reason or msg.reason or "stop")

    def _on_estop(self, key: str, payload: bytes) -> None:
        # any run's emergency stop applies: no run-id check here
        try:
            msg = Stop.decode(payload)
        except MessageError as exc:
            self.reject(Stop.SCHEMA, str(exc))
            return
        self._on_stop(key, msg, reason="estop")
        self.log.warning("emergency stop%s from %s: %s", " released" if msg.release else "", msg.sender, msg.reason)

    def _on_valence(self, key: str, msg: ValenceMsg) -> None:
        if topics.agent_of(key) != self.body or msg.agent != self.body:
            return
        try:
            self.gateway.robot.show_valence(msg.valence)
        except Exception as exc:  # noqa: BLE001 - the lights are not worth stopping a run for
            self.log.warning("could not show valence: %s", exc)

    def _on_world(self, key: str, msg: WorldState) -> None:
        if msg.done and self.until_world_done:
            self.done.set()

    # -- loops --------------------------------------------------------------------------------
    async def _publish_poses(self) -> None:
        while True:
            fused = self.gateway.pose()
            fix = self.gateway.last_fix
            sigma = fused.position_sigma_m
            msg = RobotPose.make(
                run_id=self.run_id, tick=-1, sender=self.name, body=self.body, pose=tuple(map(float, fused.pose)),
                source=fused.source, position_sigma_m=sigma if math.isfinite(sigma) else 1e9,
                heading_sigma_rad=fused.heading_sigma_rad if math.isfinite(fused.heading_sigma_rad) else 1e9,
                moving=self.gateway.moving, picked_up=self.gateway.robot.picked_up(),
                markers=list(fix.marker_ids) if fix is not None else [])
            self.publish(topics.robot_pose(self.run_id, self.body), msg)
            await asyncio.sleep(1.0 / self.pose_hz)

    async def _run_moves(self) -> None:
        while True:
            cmd = await self.commands.get()
            out = await asyncio.to_thread(self.gateway.execute, cmd.forward_m, cmd.turn_rad)
            self.outcomes += 1
            self.publish(topics.robot_outcome(self.run_id, self.body), RobotOutcome.make(
                run_id=self.run_id, tick=cmd.tick, sender=self.name, body=self.body, move_id=cmd.move_id,
                status=out.status, reason=out.reason, pose=tuple(map(float, out.pose)), seconds=out.seconds))

    async def run(self) -> int:
        r = self.run_id
        self.on(topics.robot_command(r, self.body), RobotCommand, self._on_command)
        self.on(topics.robot_heartbeat(r), Heartbeat, self._on_heartbeat)
        self.on(topics.robot_stop(r), Stop, self._on_stop)
        self.on(topics.valence(r, self.body), ValenceMsg, self._on_valence)
        self.on(topics.world_state(r), WorldState, self._on_world)
        self.bus.subscribe(topics.ESTOP, self._on_estop)
        self.announce()
        self.status("running")
        tasks = [asyncio.ensure_future(self._publish_poses()), asyncio.ensure_future(self._run_moves())]
        try:
            await self.done.wait()
        finally:
            for t in tasks:
                t.cancel()
            self.gateway.latch_stop("gateway ending")
            self.status("done", detail=f"outcomes: {self.outcomes}, safety stops: {self.gateway.safety_stops}")
        return 0

    def close(self) -> None:
        """Stop the gateway's threads and disconnect from the robot (once)."""
        if self._closed:
            return
        self._closed = True
        self.gateway.close()
        self.gateway.robot.close()
