"""A discrete move of the model as a closed-loop motion of the robot.

'forward 0.06 m' or 'turn 40 degrees' becomes wheel speeds recomputed from the
measured pose at every control step until the target is within tolerance.  The
move ends 'done', or 'failed' with a reason: no progress for a while
(blocked), too long (timeout), or the robot was lifted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .geometry import Pose2D


def wrap(a: float) -> float:
    return math.pi - (math.pi - a) % (2 * math.pi)


@dataclass(frozen=True)
class Outcome:
    status: str  # 'done' | 'failed'
    reason: str
    pose: Pose2D
    seconds: float


@dataclass
class MoveController:
    pos_tol_m: float = 0.004
    ang_tol_rad: float = math.radians(2.0)
    speed_mps: float = 0.08
    gain_turn: float = 3.0
    timeout_s: float = 4.0
    stall_s: float = 0.6  # no progress this long: blocked

    def execute(self, forward_m: float, turn_rad: float, read_pose, drive, step, dt: float = 0.02,
                lifted=lambda: False, abort=lambda: "") -> Outcome:
        """Run one move: ``read_pose()`` -> Pose2D, ``drive(l, r)`` in m/s, ``step(dt)`` lets time pass.

        ``abort()`` returns a reason ('estop', 'stopped', ...) to end the move at once, or ''.
        """
        start = read_pose()
        target_th = start.theta + turn_rad
        goal = (start.x + forward_m * math.cos(target_th), start.y + forward_m * math.sin(target_th))
        t, best, stalled = 0.0, float("inf"), 0.0
        phase = "turn" if abs(turn_rad) > 0 else "drive"
        while True:
            why = abort()
            if why:
                drive(0.0, 0.0)
                return Outcome("failed", why, read_pose(), t)
            if lifted():
                drive(0.0, 0.0)
                return Outcome("failed", "lifted", read_pose(), t)
            p = read_pose()
            if phase == "turn":
                err = wrap(target_th - p.theta)
                if abs(err) <= self.ang_tol_rad:
                    phase = "drive" if forward_m else "done"
                    best, stalled = float("inf"), 0.0
                    continue
                w = max(-2.5, min(2.5, self.gain_turn * err))
                v, remaining = 0.0, abs(err)
            elif phase == "drive":
                dx, dy = goal[0] - p.x, goal[1] - p.y
                along = dx * math.cos(target_th) + dy * math.sin(target_th)
                if along <= self.pos_tol_m:
                    phase = "done"
                    continue
                heading_err = wrap(math.atan2(dy, dx) - p.theta) if math.hypot(dx, dy) > 0.01 else 0.0
                v = min(self.speed_mps, 2.0 * along + 0.01)
                w = self.gain_turn * heading_err
                remaining = along
            else:
                drive(0.0, 0.0)
                return Outcome("done", "", read_pose(), t)
            half = 0.0225 * w
            drive(v - half, v + half)
            step(dt)
            t += dt
            if remaining < best - 1e-4:
                best, stalled = remaining, 0.0
            else:
                stalled += dt
            if stalled >= self.stall_s:
                drive(0.0, 0.0)
                return Outcome("failed", "blocked", read_pose(), t)
            if t >= self.timeout_s:
                drive(0.0, 0.0)
                return Outcome("failed", "timeout", read_pose(), t)
