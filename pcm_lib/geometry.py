"""Frames and the projective chart psi_a = phi o L_a (Model > FoC; Appendix A).

World frame: metres, X and Y on the floor, Z up.  A pose is (x, y, theta) on the
floor, theta the heading (forward = (cos theta, sin theta)).  A viewer's
Euclidean frame follows the paper: coordinates (up, right, front), the origin at
the viewer's eye, and lengths in model units (``ModelParams.unit_m``), so that
the chart parameter c is per unit.  All functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np

from .params import ModelParams


def chart_matrix(c: float) -> np.ndarray:
    """The 4x4 matrix M of the subject's projective chart (Appendix A, Proposition).

    M = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,c,1]]: axes preserved, the subject at
    the origin, identity differential at 0, nothing in front at infinity.
    """
    m = np.eye(4)
    m[3, 2] = c
    return m


def projective_chart(points: np.ndarray, c: float) -> np.ndarray:
    """phi(x, y, z) = (x, y, z) / (c z + 1): M applied in homogeneous coordinates.

    Model > FoC, eq. for phi.  Defined where c z + 1 > 0 (the represented half
    space and a little behind it); callers only map points of the field, z >= 0.
    """
    points = np.asarray(points, dtype=float)
    w = c * points[..., 2:3] + 1.0
    return points / w


def world_to_local(points_m: np.ndarray, pose: np.ndarray, params: ModelParams) -> np.ndarray:
    """L_a: world points (metres) -> the viewer's frame (up, right, front) in units.

    Appendix A: L_a is the isometry from the common frame to the agent's frame;
    the only scaling is the change of unit.  ``pose`` broadcasts against the
    leading axes of ``points_m``.
    """
    points_m = np.asarray(points_m, dtype=float)
    pose = np.asarray(pose, dtype=float)
    dx = points_m[..., 0] - pose[..., 0]
    dy = points_m[..., 1] - pose[..., 1]
    cos_t, sin_t = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    up = points_m[..., 2] - params.eye_height_m
    right = dx * sin_t - dy * cos_t
    front = dx * cos_t + dy * sin_t
    return np.stack([up, right, front], axis=-1) / params.unit_m


def psi(points_m: np.ndarray, pose: np.ndarray, params: ModelParams) -> np.ndarray:
    """psi_a = phi o L_a: world points into viewer a's projective chart (Appendix A)."""
    return projective_chart(world_to_local(points_m, pose, params), params.c)


def place(local_points_m: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Body-frame points (..., 3) placed at floor poses (..., 3), broadcast together.

    Bodies only turn about the vertical axis: they rest on the floor.
    """
    local_points_m = np.asarray(local_points_m, dtype=float)
    pose = np.asarray(pose, dtype=float)
    cos_t, sin_t = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x, y = local_points_m[..., 0], local_points_m[..., 1]
    wx = pose[..., 0] + cos_t * x - sin_t * y
    wy = pose[..., 1] + sin_t * x + cos_t * y
    wz = np.broadcast_to(local_points_m[..., 2], wx.shape)
    return np.stack([wx, wy, wz], axis=-1)


def body_vertices_world(local_vertices_m: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """A body's vertices (V, 3) placed at each pose (..., 3): (..., V, 3)."""
    return place(local_vertices_m, np.asarray(pose, dtype=float)[..., None, :])


def heading_vector(theta: np.ndarray) -> np.ndarray:
    """Unit vector of a heading on the floor."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angle in (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(theta, dtype=float), 2 * np.pi)


def bearing(viewer_pose: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Signed floor-plane angle from the viewer's heading to the target (radians)."""
    viewer_pose = np.asarray(viewer_pose, dtype=float)
    target_xy = np.asarray(target_xy, dtype=float)
    d = target_xy[..., :2] - viewer_pose[..., :2]
    return wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - viewer_pose[..., 2])


def floor_distance(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """Euclidean distance on the floor (metres)."""
    a_xy = np.asarray(a_xy, dtype=float)
    b_xy = np.asarray(b_xy, dtype=float)
    return np.hypot(b_xy[..., 0] - a_xy[..., 0], b_xy[..., 1] - a_xy[..., 1])
