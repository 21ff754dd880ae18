"""The map's markers in one frame, and which of them a fix may use."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import CameraModel
from ..markers import MarkerMap


@dataclass(frozen=True)
class Detection:
    marker_id: int
    corners: np.ndarray  # (4, 2) pixels, TL, TR, BR, BL

    @property
    def side_px(self) -> float:
        return float(np.mean(np.linalg.norm(self.corners - np.roll(self.corners, -1, axis=0), axis=1)))


class MarkerDetector:
    """OpenCV's ArUco detector for the map's dictionary, and the limits on what a fix may use:
    far or tiny markers (beyond ``max_range_m`` or under ``min_side_px``) and markers cut by the
    image's edge (corners within ``min_border_px`` of it) are left out."""

    def __init__(self, camera: CameraModel, marker_map: MarkerMap, *, max_range_m: float, min_side_px: float,
                 min_border_px: float):
        self.camera = camera
        self.map = marker_map
        self.max_range_m = max_range_m
        self.min_side_px = min_side_px
        self.min_border_px = min_border_px
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # The detector's own border test (default 3 px) also drops markers whose *white margin*
        # nears the image edge although their corners are well inside (measured: about 0.4 % of
        # frames with a marker near the edge); the corners' distance is checked in ``usable``.
        params.minDistanceToBorder = 0
        self._detector = cv2.aruco.ArucoDetector(marker_map.dictionary, params)

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Every marker of the map's dictionary found in the frame (known to the map or not)."""
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self._detector.detectMarkers(frame)
        if ids is None:
            return []
        return [Detection(int(i), c.reshape(4, 2).astype(float)) for c, i in zip(corners, ids.ravel())]

    def usable(self, detections: list[Detection]) -> tuple[list[Detection], list[int]]:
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
            if d.side_px < self.min_side_px or self.range_m(d) > self.max_range_m:
                ignored.append(d.marker_id)
                continue
            used.append(d)
        return used, sorted(set(ignored))

    def range_m(self, d: Detection) -> float:
        """Rough camera-to-marker distance from the marker's size in the image."""
        return self.camera.fx * self.map[d.marker_id].side_m / max(d.side_px, 1e-6)
