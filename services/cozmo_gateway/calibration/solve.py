"""The solve: camera intrinsics from frames of the board (OpenCV's calibrateCamera on the ChArUco corners).

Calibration model: fx, fy, cx, cy, k1, k2, p1, p2 estimated; k3 is held at 0 by default
(``DEFAULT_FLAGS``): Cozmo's lens is narrow (58 degrees) and a board of ~20 views does not
constrain a sixth-order term, which then trades off against k1, k2 and the focal length.

Reprojection errors are RMS over corners of the Euclidean pixel error (OpenCV's convention;
the localiser's per-coordinate RMS is this divided by sqrt 2).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..geometry import CameraModel
from .board import DEFAULT_BOARD, CalibrationBoard, detect_board

# k3 off (see the module docstring; on rendered frames, 10 runs of 20 views: k1 worst 0.048 off
# with k3 free, 0.011 with k3 fixed).  p1, p2 stay free: zeroing them changed nothing measurable
# on an ideal lens, and a real one may be decentred.
DEFAULT_FLAGS = cv2.CALIB_FIX_K3
# Rendered frames of the default board (40 seeds each): 6-8 usable views put fx up to 1.4 % and
# cx, cy up to 4 px off; 22-25 views, 0.7 % and 2 px.  8 is the floor, 20 or more the advice.
MIN_VIEWS = 8
MIN_CORNERS = 6  # per view; a handful of corners barely fixes the view's own pose


class CalibrationError(ValueError):
    """The frames cannot give a calibration (too few usable views, mixed sizes, no frames)."""


@dataclass(frozen=True)
class CalibrationResult:
    """Intrinsics estimated from the usable views, and how far to trust them."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...]  # k1, k2, p1, p2, k3 (OpenCV's order)
    rms_px: float  # RMS reprojection error over every corner of every used view
    per_view_px: tuple[float, ...]  # RMS of each used view, in the order of ``views``
    views: tuple[int, ...]  # indices of the frames used
    skipped: tuple[tuple[int, str], ...]  # (frame index, why) for the frames not used
    sigma: tuple[float, float, float, float]  # 1-sigma of fx, fy, cx, cy (OpenCV's estimate), pixels
    coverage: float  # fraction of a 4x4 grid of image cells that hold at least one corner
    board: CalibrationBoard = DEFAULT_BOARD
    date: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx)))

    def camera(self, base: CameraModel | None = None) -> CameraModel:
        """``base`` (the nominal model by default) with these intrinsics; the head mounting is kept."""
        return replace(base or CameraModel(), width=self.width, height=self.height, fx=self.fx, fy=self.fy,
                       cx=self.cx, cy=self.cy, dist=tuple(self.dist))


def calibrate(frames: Sequence[np.ndarray], board: CalibrationBoard = DEFAULT_BOARD, *,
              min_views: int = MIN_VIEWS, min_corners: int = MIN_CORNERS, flags: int = DEFAULT_FLAGS) -> CalibrationResult:
    """Intrinsics from frames of ``board`` (OpenCV's calibrateCamera on the ChArUco corners).

    A frame is used if it shows at least ``min_corners`` corners not all on one line.
    Raises CalibrationError if fewer than ``min_views`` frames are usable.
    """
    frames = list(frames)
    if not frames:
        raise CalibrationError("no frames given")
    cv_board = board.cv_board()
    detector = cv2.aruco.CharucoDetector(cv_board)
    size: tuple[int, int] | None = None
    obj_pts, img_pts, views, skipped = [], [], [], []
    for i, frame in enumerate(frames):
        frame = np.asarray(frame)
        if frame.ndim not in (2, 3) or frame.dtype != np.uint8:
            raise CalibrationError(f"frame {i}: expected a uint8 image, got {frame.dtype} of shape {frame.shape}")
        wh = (int(frame.shape[1]), int(frame.shape[0]))
        if size is None:
            size = wh
        elif wh != size:
            raise CalibrationError(f"frame {i}: {wh[0]}x{wh[1]}, but frame 0 is {size[0]}x{size[1]} "
                                   "(all frames must come from the same camera mode)")
        corners, ids = detect_board(frame, board, detector)
        if len(ids) < min_corners:
            skipped.append((i, f"{len(ids)} board corners (need {min_corners})" + _twice(frame, cv_board)))
            continue
        if cv_board.checkCharucoCornersCollinear(ids.reshape(-1, 1).astype(np.int32)):
            skipped.append((i, "the corners seen lie on one line"))
            continue
        obj, img = cv_board.matchImagePoints(corners.reshape(-1, 1, 2).astype(np.float32),
                                             ids.reshape(-1, 1).astype(np.int32))
        obj_pts.append(obj.reshape(-1, 3).astype(np.float32))
        img_pts.append(img.reshape(-1, 2).astype(np.float32))
        views.append(i)
    if len(views) < min_views:
        why = "; ".join(f"frame {i}: {r}" for i, r in skipped[:5]) + (" ..." if len(skipped) > 5 else "")
        raise CalibrationError(f"too few usable views: {len(views)} of {len(frames)} frames show the board well enough "
                               f"(need {min_views}; a view needs {min_corners} corners not on one line)"
                               + (f"; {why}" if why else ""))

    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    _, K, D, rvecs, tvecs, std_in, _, _ = cv2.calibrateCameraExtended(
        obj_pts, img_pts, size, None, None, flags=flags, criteria=criteria)
    # per-view errors recomputed here, so their definition is this module's (RMS Euclidean, pixels)
    sq_sums, counts = [], []
    for obj, img, rv, tv in zip(obj_pts, img_pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, D)
        e2 = np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1)
        sq_sums.append(float(e2.sum()))
        counts.append(len(e2))
    per_view = tuple(math.sqrt(s / n) for s, n in zip(sq_sums, counts))
    rms = math.sqrt(sum(sq_sums) / sum(counts))
    every = np.concatenate(img_pts)
    cells = {(min(3, int(4 * u / size[0])), min(3, int(4 * v / size[1]))) for u, v in every}
    d = tuple(float(v) for v in D.ravel())
    std = std_in.ravel()
    return CalibrationResult(
        width=size[0], height=size[1], fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
        dist=d, rms_px=rms, per_view_px=per_view, views=tuple(views), skipped=tuple(skipped),
        sigma=(float(std[0]), float(std[1]), float(std[2]), float(std[3])), coverage=len(cells) / 16.0, board=board)


def _twice(frame: np.ndarray, cv_board: cv2.aruco.CharucoBoard) -> str:
    """Why a frame may have lost every corner: a board id seen twice makes the ChArUco
    detector drop the whole frame (measured), which happens when an arena marker of the same
    dictionary is in view."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    _, ids, _ = cv2.aruco.ArucoDetector(cv_board.getDictionary()).detectMarkers(frame)
    if ids is None:
        return ""
    found, counts = np.unique(ids.ravel(), return_counts=True)
    board_ids = set(int(v) for v in cv_board.getIds().ravel())
    dup = [int(m) for m, n in zip(found, counts) if n > 1 and int(m) in board_ids]
    return f"; marker id(s) {dup} seen twice: an arena marker with an id of the board in view?" if dup else ""
