"""The physical bodies of a run, seen from what drives them (the world's ``physical.PhysicalAgents``, ``pcm replay``).

``RobotBodies`` keeps each body's latest measured pose (``RobotPose`` from its
gateway), numbers the moves it sends (``RobotCommand``; one counter for every
body, so a move id is never reused within a run), keeps the outcome of each
body's latest move, sends the heartbeat while it runs (silence for
``stop_after_s`` stops the robots) and the stop at the end.  Poses and
outcomes are taken only from the body's own gateway, through the driving
service's strict subscriptions (``base.Service.on``).
"""

from __future__ import annotations

import asyncio
from typing import Callable

from pcm_lib import topics
from pcm_lib.messages import Heartbeat, RobotCommand, RobotOutcome, RobotPose, Stop

from ..runtime.base import Service


class RobotBodies:
    def __init__(self, service: Service, bodies: tuple[str, ...], changed: asyncio.Event,
                 heartbeat_s: float = 0.03, stop_after_s: float = 0.15):
        """``service``: the one that publishes and subscribes (its name is the sender); ``changed`` is set
        on every pose or outcome taken."""
        self.service = service
        self.bodies = tuple(bodies)
        self.changed = changed
        self.heartbeat_s, self.stop_after_s = heartbeat_s, stop_after_s
        self.poses: dict[str, RobotPose] = {}
        self.outcomes: dict[str, RobotOutcome] = {}  # of each body's latest move sent
        self.sent: dict[str, int] = {}  # each body's latest move id
        self.move_ids = 0
        self._beat: asyncio.Task | None = None

    def watch(self) -> None:
        """Subscribe to each body's pose and outcomes."""
        run_id = self.service.run_id
        for b in self.bodies:
            self.service.on(topics.robot_pose(run_id, b), RobotPose, self._on_pose)
            self.service.on(topics.robot_outcome(run_id, b), RobotOutcome, self._on_outcome)

    def _on_pose(self, key: str, msg: RobotPose) -> None:
        if msg.body in self.bodies and msg.sender == topics.gateway(msg.body):
            self.poses[msg.body] = msg
            self.changed.set()
        else:
            self.service.reject(RobotPose.SCHEMA, f"pose of {msg.body!r} from {msg.sender!r}")

    def _on_outcome(self, key: str, msg: RobotOutcome) -> None:
        if msg.body not in self.bodies or msg.sender != topics.gateway(msg.body):
            self.service.reject(RobotOutcome.SCHEMA, f"outcome of {msg.body!r} from {msg.sender!r}")
            return
        if self.sent.get(msg.body) == msg.move_id:
            self.outcomes[msg.body] = msg
            self.changed.set()

    def localised(self, body: str, sigma_m: float) -> bool:
        """``body`` has a measured pose at least this certain (position sigma, metres)."""
        p = self.poses.get(body)
        return p is not None and p.source != "none" and p.position_sigma_m <= sigma_m

    def measured(self, body: str) -> tuple[float, float, float] | None:
        """The body's latest measured pose (None: none yet, or its gateway has no estimate)."""
        p = self.poses.get(body)
        return p.pose if p is not None and p.source != "none" else None

    def command(self, body: str, tick: int, forward_m: float, turn_rad: float,
                target: tuple[float, float, float]) -> int:
        """Send ``body`` a move (turn, then drive); its move id.  The body's previous outcome is forgotten."""
        self.move_ids += 1
        self.sent[body] = self.move_ids
        self.outcomes.pop(body, None)
        s = self.service
        s.publish(topics.robot_command(s.run_id, body), RobotCommand.make(
            run_id=s.run_id, tick=tick, sender=s.name, body=body, move_id=self.move_ids,
            forward_m=forward_m, turn_rad=turn_rad, target=target))
        return self.move_ids

    def outcome(self, body: str) -> RobotOutcome | None:
        """The outcome of the latest move sent to ``body``, once its gateway has reported it."""
        return self.outcomes.get(body)

    def start(self, tick: Callable[[], int] = lambda: -1) -> None:
        """Send the heartbeat every ``heartbeat_s`` from now until ``stop`` (``tick()``: the tick it names)."""
        async def beat() -> None:
            s = self.service
            while True:
                s.publish(topics.robot_heartbeat(s.run_id), Heartbeat.make(
                    run_id=s.run_id, tick=tick(), sender=s.name, stop_after_s=self.stop_after_s))
                await asyncio.sleep(self.heartbeat_s)

        if self._beat is None:
            self._beat = asyncio.ensure_future(beat())

    def stop(self, tick: int, reason: str) -> None:
        """End the heartbeat and tell every robot of the run to stop (latched by their gateways)."""
        if self._beat is not None:
            self._beat.cancel()
            self._beat = None
        s = self.service
        s.publish(topics.robot_stop(s.run_id), Stop.make(run_id=s.run_id, tick=tick, sender=s.name, reason=reason))
