"""A Cozmo's geometry: its pose on the floor and its camera (intrinsics and head mounting).

The robot core (localisation, fusion, the move controller, the driver) and the simulator
(``sim/``) both use these types; nothing here renders or talks to a robot.

Conventions.  World: metres, Z up; robot pose (x, y, theta), forward (cos theta, sin theta).
Camera: OpenCV's (x right, y down, z forward); a pose is (R, t) with X_cam = R X_world + t.
The camera sits ``height_m`` above the floor and ``forward_m`` ahead of the robot's centre
(the head pivot), optionally ``lens_offset_m`` further along its optical axis, and is
pitched up by the head angle (positive = looking up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class Pose2D(NamedTuple):
    """A robot on the floor: position (metres) and heading (radians), in some frame."""

    x: float
    y: float
    theta: float


def _fx_nominal() -> float:
    return 160.0 / math.tan(math.radians(29.0))


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics and head mounting of one Cozmo camera (nominal values by default)."""

    width: int = 320
    height: int = 240
    fx: float = field(default_factory=_fx_nominal)
    fy: float = field(default_factory=_fx_nominal)
    cx: float = 160.0
    cy: float = 120.0
    height_m: float = 0.045
    forward_m: float = 0.02
    lens_offset_m: float = 0.0
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    def camera_pose(self, robot_pose, head_angle: float) -> tuple[np.ndarray, np.ndarray]:
        """World -> camera (R, t) for a robot on the floor at ``robot_pose`` with its head at ``head_angle``."""
        x, y, theta = (float(v) for v in robot_pose)
        c, s = math.cos(theta), math.sin(theta)
        ch, sh = math.cos(head_angle), math.sin(head_angle)
        fwd = np.array([c, s, 0.0])
        z_c = np.array([ch * c, ch * s, sh])  # optical axis, pitched up by the head angle
        x_c = np.array([s, -c, 0.0])  # right
        y_c = np.cross(z_c, x_c)  # down (for a level head)
        R = np.stack([x_c, y_c, z_c])
        centre = np.array([x, y, self.height_m]) + self.forward_m * fwd + self.lens_offset_m * z_c
        return R, -R @ centre

    def robot_pose_from_camera(self, R: np.ndarray, t: np.ndarray, head_angle: float) -> Pose2D:
        """Invert the mounting: heading from the optical axis, position from the camera centre.

        Uses only the horizontal components, so a camera pose that is slightly off the
        floor-plane constraint (a free 6-DOF solve) still maps to the nearest robot pose.
        """
        R = np.asarray(R, dtype=float)
        centre = -R.T @ np.asarray(t, dtype=float).reshape(3)
        axis = R[2]
        theta = math.atan2(axis[1], axis[0])
        reach = self.forward_m + self.lens_offset_m * math.cos(head_angle)
        return Pose2D(centre[0] - reach * math.cos(theta), centre[1] - reach * math.sin(theta), theta)

    def project(self, points_world: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates and (N,) depths of world points (pinhole, no distortion)."""
        pc = np.asarray(points_world, dtype=float) @ R.T + t
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * pc[:, 0] / z + self.cx, self.fy * pc[:, 1] / z + self.cy], axis=1)
        return uv, z
