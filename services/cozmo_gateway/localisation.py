"""Where is the robot: ArUco markers in one camera frame -> robot pose (x, y, theta) in the world.

Why it is built this way (numbers measured on rendered 320x240 frames, JPEG q50):

* All known markers in the frame are solved jointly.  One face-on 4 cm marker at
  30-50 cm constrains the camera's rotation badly (5-20 degrees off is common, the
  classic planar-target ambiguity); two markers 9 cm apart pin it to a fraction of a degree.
* The robot is on the floor and the head angle is known, so the camera's height, pitch and
  roll are not unknowns.  The final estimate is a 3-DOF (x, y, theta) least-squares fit of
  the corner reprojections, started from the free 6-DOF solvePnP solution(s).  This removes
  the pitch half of the planar ambiguity; the yaw half remains for a lone face-on marker
  and shows up as a flat direction of the fit, i.e. a large heading sigma.
* A lone marker gives two IPPE solutions; both are refined.  If the two floor-constrained
  minima explain the corners about equally well, the fix is ambiguous: its sigmas are
  widened to cover both.  A lone marker's fix is always labelled 'weak' (and its sigmas get
  an extra ``single_inflation``): even unambiguous, its heading is often degrees off at
  30-50 cm.  Beyond ``single_max_range_m`` a lone marker gives no fix at all.
* Far or tiny markers (beyond ``max_range_m`` or under ``min_side_px``) are not used: their
  corners are a few pixels apart and JPEG noise dominates.
* Uncertainty: sigma_px^2 (J^T J)^-1 of the 3-DOF fit (so it grows with range, with fewer
  or closer-together markers, and with the reprojection error), times ``inflation`` for
  what the linearisation does not see (corner bias of the detector, JPEG blocks, mounting
  error), with small floors.

Reprojection errors are RMS per image coordinate, in pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from .markers import MarkerMap, local_corners
from .geometry import CameraModel, Pose2D


@dataclass(frozen=True)
class Detection:
    marker_id: int
    corners: np.ndarray  # (4, 2) pixels, TL, TR, BR, BL

    @property
    def side_px(self) -> float:
        return float(np.mean(np.linalg.norm(self.corners - np.roll(self.corners, -1, axis=0), axis=1)))


@dataclass(frozen=True)
class Fix:
    """One localisation: the robot's pose and how far to trust it."""

    pose: Pose2D  # robot (x, y, theta), world frame
    camera_R: np.ndarray  # world -> camera rotation of the floor-constrained solution
    camera_t: np.ndarray  # world -> camera translation
    marker_ids: tuple[int, ...]  # markers used in the solution
    reprojection_error_px: float  # RMS per coordinate over all used corners
    position_sigma_m: float  # 1-sigma radius (sqrt of the trace of the x, y covariance)
    heading_sigma_rad: float
    quality: str  # 'good' | 'fair' | 'weak'
    distance_m: float  # mean camera-to-marker distance
    ambiguous: bool = False  # a second, nearly as good solution exists (lone face-on marker)
    ignored_ids: tuple[int, ...] = ()  # known markers seen but not used (too far, too small, outlier)


class Localiser:
    """Robot pose from one camera frame, given the camera model and the marker map."""

    def __init__(
        self,
        camera_model: CameraModel,
        marker_map: MarkerMap,
        *,
        max_range_m: float = 1.2,
        min_side_px: float = 10.0,
        min_border_px: float = 3.0,
        single_max_range_m: float = 0.6,
        sigma_floor_px: float = 0.3,
        inflation: float = 1.5,
        single_inflation: float = 2.0,
        outlier_px: float = 2.5,
        ambiguity_chi2: float = 16.0,
        max_rms_px: float = 4.0,
    ):
        self.camera = camera_model
        self.map = marker_map
        self.max_range_m = max_range_m
        self.min_side_px = min_side_px
        self.min_border_px = min_border_px
        self.single_max_range_m = single_max_range_m
        self.sigma_floor_px = sigma_floor_px
        self.inflation = inflation
        self.single_inflation = single_inflation
        self.outlier_px = outlier_px
        self.ambiguity_chi2 = ambiguity_chi2
        self.max_rms_px = max_rms_px
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # The detector's own border test (default 3 px) also drops markers whose *white margin*
        # nears the image edge although their corners are well inside (measured: about 0.4 % of
        # frames with a marker near the edge); the corners' distance is checked in _usable.
        params.minDistanceToBorder = 0
        self._detector = cv2.aruco.ArucoDetector(marker_map.dictionary, params)
        self._K = camera_model.K
        self._lens_dist = camera_model.dist_coeffs
        self._dist = np.zeros(5)  # corners are undistorted once, then every model is a pinhole

    # detection ------------------------------------------------------------------------

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Every marker of the map's dictionary found in the frame (known to the map or not)."""
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(frame)
        if ids is None:
            return []
        return [Detection(int(i), c.reshape(4, 2).astype(float)) for c, i in zip(corners, ids.ravel())]

    def _usable(self, detections: list[Detection]) -> tuple[list[Detection], list[int]]:
        """Known, unique, near and large enough; the rest are reported as ignored."""
        counts: dict[int, int] = {}
        for d in detections:
            counts[d.marker_id] = counts.get(d.marker_id, 0) + 1
        used, ignored = [], []
        for d in detections:
            if d.marker_id not in self.map:
                continue
            if counts[d.marker_id] > 1:  # the same id twice: one is not where the map says
                ignored.append(d.marker_id)
                continue
            b = self.min_border_px
            if d.corners.min() < b or np.any(d.corners[:, 0] > self.camera.width - 1 - b) \
                    or np.any(d.corners[:, 1] > self.camera.height - 1 - b):
                ignored.append(d.marker_id)  # cut by the image edge: corners not to be trusted
                continue
            side = d.side_px
            rough_range = self.camera.fx * self.map[d.marker_id].side_m / max(side, 1e-6)
            if side < self.min_side_px or rough_range > self.max_range_m:
                ignored.append(d.marker_id)
                continue
            used.append(d)
        return used, sorted(set(ignored))

    # solving --------------------------------------------------------------------------

    def _six_dof_starts(self, dets: list[Detection]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Free camera poses to start from: the joint solve (>= 2 markers) first, then both
        IPPE solutions of the largest marker, so that a second minimum of the 3-DOF fit (the
        planar ambiguity, when markers are few and close together) is found if it exists."""
        out = self._joint_pnp(dets) if len(dets) > 1 else []
        return out + self._ippe(max(dets, key=lambda d: d.side_px))

    def _ippe(self, d: Detection) -> list[tuple[np.ndarray, np.ndarray]]:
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

    def _joint_pnp(self, dets: list[Detection]) -> list[tuple[np.ndarray, np.ndarray]]:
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

    def _fit(self, start: Pose2D, obj: np.ndarray, img: np.ndarray, head: float):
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

    def locate(self, frame: np.ndarray, head_angle: float) -> Fix | None:
        """The robot's pose from ``frame`` taken with the head at ``head_angle`` (radians), or None."""
        dets, ignored = self._usable(self.detect(frame))
        if np.any(self._lens_dist != 0):
            dets = [Detection(d.marker_id, self._undistort(d.corners)) for d in dets]
        while dets:
            if len(dets) == 1 and self._range(dets[0]) > self.single_max_range_m:
                return None  # a lone distant marker: its heading is a guess
            result = self._solve(dets, head_angle)
            if result is None:
                return None
            fix, per_marker = result
            worst = int(np.argmax(per_marker))
            if len(dets) > 1 and per_marker[worst] > self.outlier_px:
                ignored = sorted(set(ignored) | {dets[worst].marker_id})
                dets = dets[:worst] + dets[worst + 1 :]
                continue
            return replace(fix, ignored_ids=tuple(ignored))
        return None

    def _undistort(self, corners: np.ndarray) -> np.ndarray:
        pts = cv2.undistortPoints(corners.reshape(-1, 1, 2), self._K, self._lens_dist, P=self._K)
        return pts.reshape(-1, 2).astype(float)

    def _physical(self, p: np.ndarray, dets: list[Detection], head: float) -> bool:
        """Every corner in front of the camera and every marker's face towards it."""
        R, t = self.camera.camera_pose(p, head)
        centre = -R.T @ t
        for d in dets:
            mk = self.map[d.marker_id]
            _, z = self.camera.project(mk.corners_world(), R, t)
            if np.any(z < 0.01) or float(np.dot(mk.normal, centre - mk.centre)) <= 0.0:
                return False
        return True

    def _range(self, d: Detection) -> float:
        return self.camera.fx * self.map[d.marker_id].side_m / max(d.side_px, 1e-6)

    def _solve(self, dets: list[Detection], head: float):
        obj = np.concatenate([self.map.corners_world(d.marker_id) for d in dets])
        img = np.concatenate([d.corners for d in dets])
        starts6 = self._six_dof_starts(dets)
        if not starts6:
            return None
        fits = []
        for R, t in starts6:
            start = self.camera.robot_pose_from_camera(R, t, head)
            res = self._fit(start, obj, img, head)
            if np.all(np.isfinite(res.x)) and self._physical(res.x, dets, head):
                fits.append(res)
        if not fits:
            return None
        fits.sort(key=lambda r: r.cost)
        best = fits[0]
        n_res = img.size
        sse = 2.0 * best.cost
        rms = math.sqrt(sse / n_res)
        if rms > self.max_rms_px:
            return None  # the floor-plane model does not explain the corners (lifted, tilted, bad map)
        sigma_px = max(self.sigma_floor_px, math.sqrt(sse / max(n_res - 3, 1)))

        J = best.jac
        cov = sigma_px**2 * np.linalg.pinv(J.T @ J)
        # a lone marker's errors have heavy tails along the flat (yaw, lateral) direction
        inflation = self.inflation * (self.single_inflation if len(dets) == 1 else 1.0)
        pos_sigma = inflation * math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))
        head_sigma = inflation * math.sqrt(max(cov[2, 2], 0.0))
        pos_sigma = max(pos_sigma, 0.002)
        head_sigma = max(head_sigma, math.radians(0.3))

        ambiguous = False
        for alt in fits[1:]:
            dtheta = abs(_wrap(alt.x[2] - best.x[2]))
            dpos = float(np.hypot(*(alt.x[:2] - best.x[:2])))
            if dtheta < math.radians(0.5) and dpos < 0.005:
                continue  # the same minimum
            if 2.0 * (alt.cost - best.cost) / sigma_px**2 < self.ambiguity_chi2:
                ambiguous = True
                head_sigma = max(head_sigma, dtheta)
                pos_sigma = max(pos_sigma, dpos)

        x, y, th = best.x
        pose = Pose2D(float(x), float(y), float(_wrap(th)))
        R, t = self.camera.camera_pose(pose, head)
        centre = -R.T @ t
        dist = float(np.mean([np.linalg.norm(self.map[d.marker_id].centre - centre) for d in dets]))
        per_marker = np.sqrt(np.mean(best.fun.reshape(len(dets), 8) ** 2, axis=1))

        if (
            len(dets) >= 2
            and not ambiguous
            and head_sigma <= math.radians(2.0)
            and pos_sigma <= 0.015
            and rms <= 1.5
        ):
            quality = "good"
        elif len(dets) >= 2 and not ambiguous and head_sigma <= math.radians(5.0) and pos_sigma <= 0.04 and rms <= 2.0:
            quality = "fair"
        else:
            quality = "weak"

        fix = Fix(
            pose=pose,
            camera_R=R,
            camera_t=t,
            marker_ids=tuple(d.marker_id for d in dets),
            reprojection_error_px=rms,
            position_sigma_m=pos_sigma,
            heading_sigma_rad=head_sigma,
            quality=quality,
            distance_m=dist,
            ambiguous=ambiguous,
        )
        return fix, per_marker


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
