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

    Parameters
    ----------
    c : float
        The chart parameter c >= 0, per model unit: the inverse of the depth of
        field (1/c = 10 units in Table 2).

    Returns
    -------
    ndarray, shape (4, 4)
        M = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,c,1]].

    Notes
    -----
    Section 4.2.1 and Appendix A.2, Proposition 'Characterizing the subject's
    projective charts': axes preserved, the subject at the origin, identity
    differential at 0, nothing in front at infinity.
    """
    m = np.eye(4)
    m[3, 2] = c
    return m


def projective_chart(points: np.ndarray, c: float) -> np.ndarray:
    """phi(x, y, z) = (x, y, z) / (c z + 1): M applied in homogeneous coordinates.

    Parameters
    ----------
    points : ndarray, shape (..., 3)
        Points (up, right, front) in a viewer's Euclidean frame, in model units.
    c : float
        The chart parameter, per model unit.

    Returns
    -------
    ndarray, shape (..., 3)
        Their images in the projective chart, in chart units.

    Notes
    -----
    Section 4.2.1 'Projective geometry, psychophysics of appraisal and affective
    drives', the equation for phi with the M of ``chart_matrix``: the fourth
    homogeneous coordinate is c z + 1.  Defined where c z + 1 > 0 (the
    represented half space and a little behind it); callers only map points of
    the field, z >= 0.
    """
    points = np.asarray(points, dtype=float)
    w = c * points[..., 2:3] + 1.0
    return points / w


def world_to_local(points_m: np.ndarray, pose: np.ndarray, params: ModelParams) -> np.ndarray:
    """L_a: world points (metres) -> the viewer's frame (up, right, front) in units.

    Parameters
    ----------
    points_m : ndarray, shape (..., 3)
        World points (x, y, z) in metres, z up from the floor.
    pose : ndarray, shape (..., 3), broadcastable with the leading axes of ``points_m``
        The viewer's floor pose (x, y, theta) in metres and radians.
    params : ModelParams
        Gives the model unit ``unit_m`` and the eye height ``eye_height_m``.

    Returns
    -------
    ndarray, shape (..., 3)
        (up, right, front) in model units, the origin at the viewer's eye.

    Notes
    -----
    Appendix A.2: L_a is the isometry from the common frame to the agent's
    frame, psi_a = phi o L_a; the only scaling is the change of unit
    (docs/model.md, rows 'model unit' and 'eye height').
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
    """psi_a = phi o L_a: world points into viewer a's projective chart (Appendix A).

    Parameters
    ----------
    points_m : ndarray, shape (..., 3)
        World points in metres.
    pose : ndarray, shape (..., 3), broadcastable with the leading axes of ``points_m``
        The viewer's floor pose (x, y, theta) in metres and radians.
    params : ModelParams
        Gives the unit, the eye height and c.

    Returns
    -------
    ndarray, shape (..., 3)
        The points in the viewer's projective chart (up, right, front), in chart units.

    Notes
    -----
    Appendix A.2, psi_a = phi o L_a (``world_to_local``, then ``projective_chart``).
    """
    return projective_chart(world_to_local(points_m, pose, params), params.c)


def place(local_points_m: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Body-frame points (..., 3) placed at floor poses (..., 3), broadcast together.

    Parameters
    ----------
    local_points_m : ndarray, shape (..., 3)
        Points in a body's own frame (forward, left, up), in metres.
    pose : ndarray, shape (..., 3), broadcastable with ``local_points_m``
        Floor poses (x, y, theta) in metres and radians.

    Returns
    -------
    ndarray, the broadcast shape (..., 3)
        The points in the world frame, in metres.

    Notes
    -----
    Bodies only turn about the vertical axis: they rest on the floor plane of
    Section 5.1 'General setting of simulations'.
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
    """A body's vertices (V, 3) placed at each pose (..., 3): (..., V, 3).

    Parameters
    ----------
    local_vertices_m : ndarray, shape (V, 3)
        The body's mesh vertices in its own frame, in metres.
    pose : ndarray, shape (..., 3)
        Floor poses (x, y, theta) in metres and radians.

    Returns
    -------
    ndarray, shape (..., V, 3)
        The vertices in the world frame, in metres, for each pose.

    Notes
    -----
    The bodies are the robots' and cubes' meshes at a 1:1 scale of Section 6.4
    'Current limitations and perspectives' (bounding boxes in the paper's runs);
    ``place`` does the placing.
    """
    return place(local_vertices_m, np.asarray(pose, dtype=float)[..., None, :])


def heading_vector(theta: np.ndarray) -> np.ndarray:
    """Unit vector of a heading on the floor.

    Parameters
    ----------
    theta : ndarray, any shape
        Headings in radians, 0 along the world's X axis.

    Returns
    -------
    ndarray, shape theta.shape + (2,)
        (cos theta, sin theta): the agent's orientation w of Appendix C.1
        'Approach-Avoidance metrics'.
    """
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angle in (-pi, pi].

    Parameters
    ----------
    theta : ndarray, any shape
        Angles in radians.

    Returns
    -------
    ndarray, the shape of ``theta``
        The same angles in (-pi, pi], radians.

    Notes
    -----
    Used for the eccentricity eps of zeta (docs/model.md, row 'eccentricity eps
    in zeta').
    """
    return np.pi - np.mod(np.pi - np.asarray(theta, dtype=float), 2 * np.pi)


def bearing(viewer_pose: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Signed floor-plane angle from the viewer's heading to the target (radians).

    Parameters
    ----------
    viewer_pose : ndarray, shape (..., 3)
        The viewer's floor pose (x, y, theta) in metres and radians.
    target_xy : ndarray, shape (..., 2) or (..., 3)
        The target's floor position in metres.

    Returns
    -------
    ndarray, shape (...)
        The angle in (-pi, pi], positive to the viewer's left.

    Notes
    -----
    Its magnitude is the eccentricity eps of Section 4.2.2 before scaling
    (docs/model.md, row 'eccentricity eps in zeta'), and the test of the
    horizontal aperture (docs/model.md, row 'what an agent witnesses').
    """
    viewer_pose = np.asarray(viewer_pose, dtype=float)
    target_xy = np.asarray(target_xy, dtype=float)
    d = target_xy[..., :2] - viewer_pose[..., :2]
    return wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - viewer_pose[..., 2])


def floor_distance(a_xy: np.ndarray, b_xy: np.ndarray) -> np.ndarray:
    """Euclidean distance on the floor (metres).

    Parameters
    ----------
    a_xy : ndarray, shape (..., 2) or (..., 3)
        First floor positions in metres (a pose's heading is ignored).
    b_xy : ndarray, broadcastable with ``a_xy``
        Second floor positions in metres.

    Returns
    -------
    ndarray, the broadcast leading shape
        Distances in metres.

    Notes
    -----
    The omega of Section 4.2.2 once divided by the unit (docs/model.md, row
    'omega in rho'), and the AA move metric of Appendix C.1.
    """
    a_xy = np.asarray(a_xy, dtype=float)
    b_xy = np.asarray(b_xy, dtype=float)
    return np.hypot(b_xy[..., 0] - a_xy[..., 0], b_xy[..., 1] - a_xy[..., 1])
