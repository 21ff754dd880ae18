"""A simulated Cozmo body: differential drive, drifting odometry, a head.

What the gateway gets from a real robot through pycozmo — wheel commands in
mm/s, an odometry pose in the robot's own origin (reset at start and when it is
lifted), a head angle — reproduced with the robot's geometry (track 45 mm, top
wheel speed 200 mm/s) and odometry that slips: each wheel's travel is misread
by a small bias and noise, so dead reckoning drifts as a real one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import Pose2D

TRACK_M = 0.045
TOP_SPEED_MPS = 0.200
HEAD_MIN_RAD, HEAD_MAX_RAD = math.radians(-25.0), math.radians(44.5)  # the head's travel


def integrate(pose: Pose2D, left_m: float, right_m: float, track_m: float = TRACK_M) -> Pose2D:
    """Exact arc of a differential drive whose wheels travel left_m and right_m."""
    d = (left_m + right_m) / 2.0
    dth = (right_m - left_m) / track_m
    if abs(dth) < 1e-12:
        return Pose2D(pose.x + d * math.cos(pose.theta), pose.y + d * math.sin(pose.theta), pose.theta)
    r = d / dth
    th = pose.theta + dth
    return Pose2D(pose.x + r * (math.sin(th) - math.sin(pose.theta)),
                  pose.y - r * (math.cos(th) - math.cos(pose.theta)), th)


@dataclass
class SimulatedCozmo:
    """Ground truth and the robot's own odometry, advanced in steps of ``dt``."""

    pose: Pose2D  # true pose, world frame
    rng: np.random.Generator
    slip_bias: tuple[float, float] = (0.02, -0.015)  # relative misreading of each wheel's travel
    slip_noise: float = 0.01
    head_angle: float = 0.0
    blocked: bool = False  # something in front: the wheels turn, the body does not advance
    lifted: bool = False
    odometry: Pose2D = field(default=Pose2D(0.0, 0.0, 0.0))  # in the odometry origin
    # Cozmo's own pose angle comes from its gyro, not from the treads: with a gyro the odometry
    # heading follows the true turning (scale error and drift below) while the position slips
    gyro: bool = False
    gyro_scale: float = 0.003
    gyro_drift_rad_s: float = math.radians(0.05)
    _wheels: tuple[float, float] = (0.0, 0.0)

    def drive_wheels(self, left_mps: float, right_mps: float) -> None:
        lim = TOP_SPEED_MPS
        self._wheels = (max(-lim, min(lim, left_mps)), max(-lim, min(lim, right_mps)))

    def stop(self) -> None:
        self._wheels = (0.0, 0.0)

    def set_head_angle(self, angle: float) -> None:
        self.head_angle = max(HEAD_MIN_RAD, min(HEAD_MAX_RAD, angle))

    def reset_odometry(self) -> None:
        """What pycozmo does at start and when the robot is picked up."""
        self.odometry = Pose2D(0.0, 0.0, 0.0)

    def step(self, dt: float) -> None:
        left, right = self._wheels[0] * dt, self._wheels[1] * dt
        if not self.lifted:
            if self.blocked and left + right > 0:
                fwd = (left + right) / 2.0
                left, right = left - fwd, right - fwd  # it can still turn on the spot
            self.pose = integrate(self.pose, left, right)
        nl = left * (1.0 + self.slip_bias[0] + self.slip_noise * self.rng.standard_normal())
        nr = right * (1.0 + self.slip_bias[1] + self.slip_noise * self.rng.standard_normal())
        if not self.lifted:
            before = self.odometry.theta
            self.odometry = integrate(self.odometry, nl, nr)
            if self.gyro:
                turned = (right - left) / TRACK_M
                self.odometry = self.odometry._replace(
                    theta=before + turned * (1.0 + self.gyro_scale) + self.gyro_drift_rad_s * dt)
