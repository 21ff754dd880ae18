"""The robot's (x, y, theta) from the corners of the markers used: free 6-DOF camera poses to
start from, each refined by a 3-DOF fit of the corner reprojections with the robot on the floor
and the head angle known; the fits that leave the camera behind a marker are dropped."""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from ..geometry import CameraModel, Pose2D
from ..markers import MarkerMap, local_corners
from .detection import Detection


class FloorSolver:
    """The camera model and the marker map a fit needs; corners come undistorted (a pinhole)."""

    def __init__(self, camera: CameraModel, marker_map: MarkerMap):
        self.camera = camera
        self.map = marker_map
        self._K = camera.K
        self._dist = np.zeros(5)  # corners are undistorted once, then every model is a pinhole

    def fits(self, dets: list[Detection], head: float) -> list[OptimizeResult]:
        """Every physical floor fit of the corners of ``dets``, best (least cost) first; empty if none."""
        obj = np.concatenate([self.map.corners_world(d.marker_id) for d in dets])
        img = np.concatenate([d.corners for d in dets])
        fits = []
        for R, t in self.six_dof_starts(dets):
            start = self.camera.robot_pose_from_camera(R, t, head)
            res = self.fit(start, obj, img, head)
            if np.all(np.isfinite(res.x)) and self.physical(res.x, dets, head):
                fits.append(res)
        fits.sort(key=lambda r: r.cost)
        return fits

    # starts -------------------------------------------------------------------------------

    def six_dof_starts(self, dets: list[Detection]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Free camera poses to start from: the joint solve (>= 2 markers) first, then both
        IPPE solutions of the largest marker, so that a second minimum of the 3-DOF fit (the
        planar ambiguity, when markers are few and close together) is found if it exists."""
        out = self.joint_pnp(dets) if len(dets) > 1 else []
        return out + self.ippe(max(dets, key=lambda d: d.side_px))

    def ippe(self, d: Detection) -> list[tuple[np.ndarray, np.ndarray]]:
        """Both IPPE_SQUARE solutions of one marker, as world -> camera poses."""
        mk = self.map[d.marker_id]
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            local_corners(mk.side_m), d.corners, self._K, self._dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        a = mk.transform[:3, :3]
        b = mk.transform[:3, 3]
        out = []
        for rv, tv in zip(rvecs[:n], tvecs[:n]):
            r_mc, _ = cv2.Rodrigues(rv)
            r = r_mc @ a.T  # X_cam = R_mc A^T (X_w - b) + t
            out.append((r, tv.reshape(3) - r @ b))
        return out

    def joint_pnp(self, dets: list[Detection]) -> list[tuple[np.ndarray, np.ndarray]]:
        """One world -> camera pose from the corners of every marker at once (SQPnP, then refined)."""
        obj = np.concatenate([self.map.corners_world(d.marker_id) for d in dets])
        img = np.concatenate([d.corners for d in dets])
        ok, rv, tv = cv2.solvePnP(obj, img, self._K, self._dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return []
        ok, rv, tv = cv2.solvePnP(obj, img, self._K, self._dist, rv, tv, useExtrinsicGuess=True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return []
        return [(cv2.Rodrigues(rv)[0], tv.reshape(3))]

    # the fit ------------------------------------------------------------------------------

    def fit(self, start: Pose2D, obj: np.ndarray, img: np.ndarray, head: float) -> OptimizeResult:
        """3-DOF (x, y, theta) reprojection fit: the robot is on the floor, the head angle known.

        Residuals and Jacobian in closed form (the same mounting as ``CameraModel.camera_pose``:
        camera centre ``forward_m + lens_offset_m cos(head)`` ahead of the robot, optical axis
        pitched up by ``head``): a numerical Jacobian made a fix five times slower.
        """
        cam = self.camera
        ch, sh = math.cos(head), math.sin(head)
        reach = cam.forward_m + cam.lens_offset_m * ch
        zc = cam.height_m + cam.lens_offset_m * sh
        X, Y, Z = obj[:, 0], obj[:, 1], obj[:, 2]
        dz = Z - zc
        target = img.ravel()

        def parts(p):
            c, s = math.cos(p[2]), math.sin(p[2])
            dx = X - p[0] - reach * c
            dy = Y - p[1] - reach * s
            px = s * dx - c * dy
            py = sh * (c * dx + s * dy) - ch * dz
            pz = ch * (c * dx + s * dy) + sh * dz
            return c, s, dx, dy, px, py, pz

        def residuals(p):
            _, _, _, _, px, py, pz = parts(p)
            pz = np.maximum(pz, 1e-3)  # behind the camera: keep finite, the fit moves away
            uv = np.stack([cam.fx * px / pz + cam.cx, cam.fy * py / pz + cam.cy], axis=1)
            return uv.ravel() - target

        def jacobian(p):
            c, s, dx, dy, px, py, pz = parts(p)
            pz = np.maximum(pz, 1e-3)
            lat = -s * dx + c * dy
            d_px = np.stack([np.full_like(dx, -s), np.full_like(dx, c), c * dx + s * dy + reach], axis=1)
            d_py = np.stack([np.full_like(dx, -sh * c), np.full_like(dx, -sh * s), sh * lat], axis=1)
            d_pz = np.stack([np.full_like(dx, -ch * c), np.full_like(dx, -ch * s), ch * lat], axis=1)
            du = cam.fx * (d_px * pz[:, None] - px[:, None] * d_pz) / (pz**2)[:, None]
            dv = cam.fy * (d_py * pz[:, None] - py[:, None] * d_pz) / (pz**2)[:, None]
            return np.stack([du, dv], axis=1).reshape(-1, 3)

        return least_squares(residuals, np.asarray(start, dtype=float), jac=jacobian, method="lm",
                             x_scale=[0.01, 0.01, 0.02])

    def physical(self, p: np.ndarray, dets: list[Detection], head: float) -> bool:
        """Every corner in front of the camera and every marker's face towards it."""
        R, t = self.camera.camera_pose(p, head)
        centre = -R.T @ t
        for d in dets:
            mk = self.map[d.marker_id]
            _, z = self.camera.project(mk.corners_world(), R, t)
            if np.any(z < 0.01) or float(np.dot(mk.normal, centre - mk.centre)) <= 0.0:
                return False
        return True


def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
