"""The localiser: a frame and the head angle -> a ``Fix``, or None (the reasons in the package's docstring)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..geometry import CameraModel, Pose2D
from ..markers import MarkerMap
from .detection import Detection, MarkerDetector
from .floor_fit import FloorSolver, wrap
from .trust import FixTrust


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
    """Robot pose from one camera frame, given the camera model and the marker map.

    Its parts: ``detector`` (which markers are seen and usable), ``solver`` (floor fits of
    their corners), ``trust`` (sigmas and quality of the best fit).
    """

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
        self.single_max_range_m = single_max_range_m
        self.outlier_px = outlier_px
        self.detector = MarkerDetector(camera_model, marker_map, max_range_m=max_range_m, min_side_px=min_side_px,
                                       min_border_px=min_border_px)
        self.solver = FloorSolver(camera_model, marker_map)
        self.trust = FixTrust(sigma_floor_px=sigma_floor_px, inflation=inflation, single_inflation=single_inflation,
                              ambiguity_chi2=ambiguity_chi2, max_rms_px=max_rms_px)
        self._K = camera_model.K
        self._lens_dist = camera_model.dist_coeffs

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Every marker of the map's dictionary found in the frame (known to the map or not)."""
        return self.detector.detect(frame)

    def locate(self, frame: np.ndarray, head_angle: float) -> Fix | None:
        """The robot's pose from ``frame`` taken with the head at ``head_angle`` (radians), or None."""
        dets, ignored = self.detector.usable(self.detect(frame))
        if np.any(self._lens_dist != 0):
            dets = [Detection(d.marker_id, self._undistort(d.corners)) for d in dets]
        while dets:
            if len(dets) == 1 and self.detector.range_m(dets[0]) > self.single_max_range_m:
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

    def _solve(self, dets: list[Detection], head: float) -> tuple[Fix, np.ndarray] | None:
        """The fix from the markers ``dets`` and each marker's RMS reprojection error, or None."""
        fits = self.solver.fits(dets, head)
        if not fits:
            return None
        trust = self.trust.assess(fits, len(dets))
        if trust is None:
            return None
        best = fits[0]
        x, y, th = best.x
        pose = Pose2D(float(x), float(y), float(wrap(th)))
        R, t = self.camera.camera_pose(pose, head)
        centre = -R.T @ t
        dist = float(np.mean([np.linalg.norm(self.map[d.marker_id].centre - centre) for d in dets]))
        per_marker = np.sqrt(np.mean(best.fun.reshape(len(dets), 8) ** 2, axis=1))
        fix = Fix(
            pose=pose,
            camera_R=R,
            camera_t=t,
            marker_ids=tuple(d.marker_id for d in dets),
            reprojection_error_px=trust.rms_px,
            position_sigma_m=trust.position_sigma_m,
            heading_sigma_rad=trust.heading_sigma_rad,
            quality=trust.quality,
            distance_m=dist,
            ambiguous=trust.ambiguous,
        )
        return fix, per_marker
