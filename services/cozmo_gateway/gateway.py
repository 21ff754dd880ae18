"""One robot's gateway core: localisation, fused pose, closed-loop moves, the safety stop.

No bus here (``service.py`` wires it to Zenoh).  The robot is anything with the
``robot.PycozmoRobot`` interface.  Camera frames arrive on the robot driver's
thread and are localised there; moves run in a worker thread; a watchdog
thread stops the wheels when whoever commands the robot falls silent (no
heartbeat for ``stop_after_s``), when a stop is latched, or when the robot is
lifted — whatever the move's own loop is doing.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from .controller import MoveController, Outcome
from .fusion import FusedPose, PoseFusion, compose
from .geometry import Pose2D
from .localisation import Localiser

log = logging.getLogger("pcm.gateway")


@dataclass(frozen=True)
class SafetyState:
    halted: bool
    reason: str


class Gateway:
    """Everything the gateway does for one robot, minus the bus."""

    def __init__(self, robot, localiser: Localiser, fusion: PoseFusion | None = None,
                 controller: MoveController | None = None, watchdog_period_s: float = 0.01):
        self.robot = robot
        self.localiser = localiser
        self.fusion = fusion or PoseFusion()
        self.controller = controller or MoveController()
        self._lock = threading.Lock()  # fusion state and the drive gate
        self._origin: int | None = None
        self.last_fix = None
        self.fixes = 0
        self.frames = 0
        # safety: the wheels may turn only while heartbeats are fresh and no stop is latched
        self._heartbeat_at = -math.inf
        self._stop_after = 0.15
        self.resume_within_s = 1.0
        self._latched = ""  # reason of a latched stop ('' when none)
        self._moving = False
        self.safety_stops = 0
        self._quit = threading.Event()
        robot.on_frame(self._on_frame)
        self._watchdog = threading.Thread(target=self._watch, args=(watchdog_period_s,), name="gateway-watchdog",
                                          daemon=True)
        self._watchdog.start()

    @property
    def moving(self) -> bool:
        return self._moving

    # -- pose ---------------------------------------------------------------------------------
    def _on_frame(self, frame, head_angle: float, odometry: Pose2D, origin: int) -> None:
        fix = self.localiser.locate(frame, head_angle)
        with self._lock:
            self.frames += 1
            self._check_origin(origin)
            if fix is not None:
                self.last_fix = fix
                if self.fusion.fix(fix, odometry):
                    self.fixes += 1

    def _check_origin(self, origin: int) -> None:
        if origin != self._origin:  # pycozmo reset the odometry origin (start, put down after a lift)
            self._origin = origin
            self.fusion.reset_odometry()

    def pose(self) -> FusedPose:
        odo, origin = self.robot.odometry()
        with self._lock:
            self._check_origin(origin)
            return self.fusion.update(odo)

    # -- safety -------------------------------------------------------------------------------
    def heartbeat(self, stop_after_s: float) -> None:
        self._stop_after = stop_after_s
        self._heartbeat_at = time.monotonic()

    def latch_stop(self, reason: str) -> None:
        """Stop now and refuse to move until ``release``."""
        with self._lock:
            self._latched = reason or "stop"
        self._halt(reason)

    def release(self) -> None:
        with self._lock:
            self._latched = ""

    def safety(self) -> SafetyState:
        if self._latched:
            return SafetyState(True, self._latched)
        if time.monotonic() - self._heartbeat_at > self._stop_after:
            return SafetyState(True, "stopped")  # nobody is saying 'keep going'
        if self.robot.picked_up():
            return SafetyState(True, "lifted")
        return SafetyState(False, "")

    def _halt(self, reason: str) -> None:
        with self._lock:
            was = self._moving
            self._moving = False
            self.robot.stop()
        if was:
            self.safety_stops += 1
            log.warning("robot stopped: %s", reason)

    def _watch(self, period: float) -> None:
        while not self._quit.wait(period):
            if self._moving:
                s = self.safety()
                if s.halted:
                    self._halt(s.reason)

    def _drive(self, left: float, right: float) -> None:
        with self._lock:
            if left == 0.0 and right == 0.0:
                self._moving = False
                self.robot.stop()
                return
            if self.safety().halted:  # the watchdog's stop is final for this move
                return
            self._moving = True
            self.robot.drive_wheels(left, right)

    # -- moves --------------------------------------------------------------------------------
    def execute(self, forward_m: float, turn_rad: float, dt: float = 0.02) -> Outcome:
        """One discrete move, closed-loop on the measured pose (blocking: run it in a thread).

        During the move the controller sees the odometry carried through the
        anchor the move started from: a marker fix arriving mid-move would make
        the pose jump by its error, and chasing the goal after such a jump
        swerves a 6 cm step by tens of degrees.  Fixes still go into the fused
        pose, which the outcome reports.
        """
        fused = self.pose()
        if not math.isfinite(fused.position_sigma_m):
            return Outcome("failed", "no-pose", fused.pose, 0.0)
        s = self.safety()
        if s.halted:
            return Outcome("failed", s.reason, fused.pose, 0.0)
        with self._lock:
            anchor = self.fusion.anchor

        def read_pose() -> Pose2D:
            odo, origin = self.robot.odometry()
            if origin != self._origin:  # odometry reset mid-move (lifted): no frame to drive in
                return self.pose().pose
            return compose(anchor, odo)

        out = self.controller.execute(forward_m, turn_rad, read_pose=read_pose, drive=self._drive, step=time.sleep,
                                      dt=dt, lifted=self.robot.picked_up, abort=self._hold_or_abort)
        return Outcome(out.status, out.reason, self.pose().pose, out.seconds)

    def _hold_or_abort(self) -> str:
        """'' to go on; else why the move ends.

        A silence is waited out for ``resume_within_s`` with the wheels stopped
        (the watchdog stopped them): a loaded machine can miss a few heartbeats,
        and failing the move would make the model believe the body was blocked.
        A latched stop or a lift ends the move at once.
        """
        s = self.safety()
        if s.halted and s.reason == "stopped":
            end = time.monotonic() + self.resume_within_s
            while s.halted and s.reason == "stopped" and time.monotonic() < end:
                time.sleep(0.01)
                s = self.safety()
        return s.reason if s.halted else ""

    def close(self) -> None:
        self._quit.set()
        self._watchdog.join(1.0)
        self._halt("closing")
