"""Camera intrinsics of one Cozmo from views of a printed ChArUco board (``pcm calibrate``).

The localiser's poses are only as good as fx, fy, cx, cy and the distortion: a focal length
5 % off is a range 5 % off.  The nominal values (about 58 degrees horizontal at 320x240,
``CameraModel()``) stay the default when there is no calibration file.

Why a ChArUco board: its corners are chessboard corners (sub-pixel accurate, unlike marker
corners) and every corner is identified by the markers next to it, so a view that shows only
part of the board still counts; at 15 cm Cozmo sees about a third of an A4 page.

Calibration model: fx, fy, cx, cy, k1, k2, p1, p2 estimated; k3 is held at 0 by default
(``DEFAULT_FLAGS``): Cozmo's lens is narrow (58 degrees) and a board of ~20 views does not
constrain a sixth-order term, which then trades off against k1, k2 and the focal length.

Reprojection errors are RMS over corners of the Euclidean pixel error (OpenCV's convention;
the localiser's per-coordinate RMS is this divided by sqrt 2).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import struct
import sys
import tomllib
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .markers import DEFAULT_DICTIONARY, MarkerMapError, aruco_dictionary, dictionary_size
from .geometry import CameraModel

INCH_M = 0.0254
A4_M = (0.210, 0.297)
# k3 off (see the module docstring; on rendered frames, 10 runs of 20 views: k1 worst 0.048 off
# with k3 free, 0.011 with k3 fixed).  p1, p2 stay free: zeroing them changed nothing measurable
# on an ideal lens, and a real one may be decentred.
DEFAULT_FLAGS = cv2.CALIB_FIX_K3
# Rendered frames of the default board (40 seeds each): 6-8 usable views put fx up to 1.4 % and
# cx, cy up to 4 px off; 22-25 views, 0.7 % and 2 px.  8 is the floor, 20 or more the advice.
MIN_VIEWS = 8
MIN_CORNERS = 6  # per view; a handful of corners barely fixes the view's own pose
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


class CalibrationError(ValueError):
    """The frames cannot give a calibration (too few usable views, mixed sizes, no frames)."""


class CalibrationFileError(ValueError):
    """A calibration file that cannot be trusted; the message names the file and the field."""


@dataclass(frozen=True)
class CalibrationBoard:
    """A ChArUco board: squares_x by squares_y chessboard squares, a marker in every white one.

    The defaults fit an A4 page (150 x 210 mm) and suit Cozmo's 320x240 camera at 15-40 cm:
    at 40 cm a 22 mm marker is about 16 px (2.6 px per module of a 4x4 marker, still
    decoded on JPEG-50 frames); at 15 cm a 30 mm square is 58 px and a view still holds
    a dozen corners.  4x4 markers because they need the fewest pixels per marker.
    Distances are metres; ``marker_m`` is the black square of a marker.
    """

    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.030
    marker_m: float = 0.022
    dictionary: str = DEFAULT_DICTIONARY

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 3:
                raise ValueError(f"{name}: expected an integer of at least 3, got {v!r}")
        for name in ("square_m", "marker_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a positive length in metres, got {v!r}")
            if v > 0.5:
                raise ValueError(f"{name}: {v} m is implausibly large (metres, not millimetres?)")
        if not self.marker_m < self.square_m:
            raise ValueError(f"marker_m: the marker ({self.marker_m} m) must be smaller than its square ({self.square_m} m)")
        try:
            size = dictionary_size(aruco_dictionary(self.dictionary))
        except MarkerMapError as exc:
            raise ValueError(str(exc)) from None
        needed = (self.squares_x * self.squares_y) // 2
        if needed > size:
            raise ValueError(f"dictionary: {self.dictionary} has {size} markers, the board needs {needed}")

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), float(self.square_m), float(self.marker_m),
                                      aruco_dictionary(self.dictionary))

    def detector(self) -> cv2.aruco.CharucoDetector:
        return cv2.aruco.CharucoDetector(self.cv_board())

    def describe(self) -> str:
        w, h = self.size_m
        return (f"ChArUco {self.squares_x}x{self.squares_y}, squares {self.square_m * 1000:.1f} mm, "
                f"markers {self.marker_m * 1000:.1f} mm, {self.dictionary} ({w * 1000:.0f} x {h * 1000:.0f} mm)")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "CalibrationBoard":
        known = {f for f in cls.__dataclass_fields__}
        for key in data:
            if key not in known:
                raise ValueError(f"{key}: unknown field (expected one of {sorted(known)})")
        return cls(**dict(data))


DEFAULT_BOARD = CalibrationBoard()


# printing ---------------------------------------------------------------------------------


def board_image(board: CalibrationBoard = DEFAULT_BOARD, dpi: int = 300, margin_m: float = 0.01,
                caption: bool = True) -> np.ndarray:
    """uint8 image of the board for printing at ``dpi``, inside a white margin of ``margin_m``.

    The caption (in the margin) records the board's parameters, which the calibration needs:
    a printout without them is a guess later.
    """
    if isinstance(dpi, bool) or not isinstance(dpi, int) or dpi < 50:
        raise ValueError(f"dpi: expected an integer of at least 50, got {dpi!r}")
    px_per_m = dpi / INCH_M
    bw, bh = (int(round(v * px_per_m)) for v in board.size_m)
    margin = int(round(margin_m * px_per_m))
    img = board.cv_board().generateImage((bw + 2 * margin, bh + 2 * margin), marginSize=margin, borderBits=1)
    if caption and margin >= 12:
        text = board.describe() + f"; image at {dpi} dpi, print at 100 % scale"
        height = 0.35 * margin
        scale = height / cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)[0][1]
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        if tw > bw:
            scale *= bw / tw
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        org = (margin, bh + margin + (margin + th) // 2)
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, 0, max(1, int(round(scale * 1.5))), cv2.LINE_AA)
    return img


def save_board_image(path: str | Path, board: CalibrationBoard = DEFAULT_BOARD, dpi: int = 300,
                     margin_m: float = 0.01) -> Path:
    """Write ``board_image`` as a PNG that carries its dpi, so that printing at 100 % gives the right size."""
    path = Path(path)
    ok, buf = cv2.imencode(".png", board_image(board, dpi, margin_m))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(_with_png_dpi(buf.tobytes(), dpi))
    return path


def _with_png_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk (pixels per metre) after IHDR; OpenCV writes none."""
    ppm = int(round(dpi / INCH_M))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_ihdr = 8 + 4 + 4 + 13 + 4
    return png[:end_of_ihdr] + chunk + png[end_of_ihdr:]


# calibration ------------------------------------------------------------------------------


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


def detect_board(frame: np.ndarray, board: CalibrationBoard = DEFAULT_BOARD,
                 detector: cv2.aruco.CharucoDetector | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) ChArUco corners and their (N,) ids found in ``frame`` (empty arrays if none)."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    corners, ids, _, _ = (detector or board.detector()).detectBoard(frame)
    if ids is None or len(ids) == 0:
        return np.empty((0, 2)), np.empty(0, dtype=int)
    return corners.reshape(-1, 2).astype(float), ids.ravel().astype(int)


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


# calibration file -------------------------------------------------------------------------

_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy", "dist")
_OPTIONAL = ("rms_px", "views", "date", "board")


def save_calibration(path: str | Path, result: CalibrationResult) -> Path:
    """Write the calibration as TOML (the format ``load_camera`` reads)."""
    path = Path(path)
    b = result.board

    def num(v: float) -> str:
        if not math.isfinite(v):
            raise CalibrationError(f"cannot save a non-finite value {v!r}")
        return repr(float(v))

    lines = [
        "# Intrinsics of one Cozmo camera, from `pcm calibrate` (a ChArUco board, OpenCV's calibrateCamera).",
        "# Pixels; OpenCV's pinhole model, dist = [k1, k2, p1, p2, k3].  rms_px: RMS reprojection error per",
        "# board corner over the views used (sub-pixel is good).",
        f"width = {int(result.width)}",
        f"height = {int(result.height)}",
        f"fx = {num(result.fx)}",
        f"fy = {num(result.fy)}",
        f"cx = {num(result.cx)}",
        f"cy = {num(result.cy)}",
        f"dist = [{', '.join(num(v) for v in result.dist)}]",
        f"rms_px = {num(result.rms_px)}",
        f"views = {result.n_views}",
        f'date = "{result.date}"',
        "",
        "[board]",
        f"squares_x = {b.squares_x}",
        f"squares_y = {b.squares_y}",
        f"square_m = {num(b.square_m)}",
        f"marker_m = {num(b.marker_m)}",
        f'dictionary = "{b.dictionary}"',
        "",
    ]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def nominal_camera() -> CameraModel:
    """Cozmo's nominal camera: 320x240, about 58 degrees horizontal, no distortion."""
    return CameraModel()


def load_camera(path: str | Path | None, base: CameraModel | None = None) -> CameraModel:
    """The camera of a calibration file, or the nominal one when ``path`` is None.

    Only the intrinsics come from the file; the head mounting (height, forward offset) is
    ``base``'s (nominal by default).
    """
    base = base or nominal_camera()
    if path is None:
        return base
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationFileError(f"{path}: no such calibration file (write one with `pcm calibrate`, "
                                   "or give none for Cozmo's nominal intrinsics)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"{path}: cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationFileError(f"{path}: not valid TOML: {exc}") from None
    try:
        return camera_from_dict(data, base)
    except CalibrationFileError as exc:
        raise CalibrationFileError(f"{path}: {exc}") from None


def camera_from_dict(data: Mapping[str, Any], base: CameraModel | None = None) -> CameraModel:
    """CameraModel from the parsed calibration file; a bad field raises CalibrationFileError naming it."""
    for key in data:
        if key not in _REQUIRED + _OPTIONAL:
            raise CalibrationFileError(f"{key}: unknown field (expected one of {sorted(_REQUIRED + _OPTIONAL)})")
    for key in _REQUIRED:
        if key not in data:
            raise CalibrationFileError(f"{key}: missing")
    width, height = (_int(data, k, minimum=1) for k in ("width", "height"))
    fx, fy = (_float(data, k) for k in ("fx", "fy"))
    for key, f, extent in (("fx", fx, width), ("fy", fy, height)):
        if f <= 0:
            raise CalibrationFileError(f"{key}: expected a positive focal length in pixels, got {f!r}")
        fov = math.degrees(2.0 * math.atan(extent / (2.0 * f)))
        if not 10.0 <= fov <= 150.0:
            raise CalibrationFileError(f"{key}: {f} px gives a {fov:.0f} degree field of view over {extent} px "
                                       "(pixels, not millimetres? or the wrong image size?)")
    cx, cy = _float(data, "cx"), _float(data, "cy")
    if not 0.0 <= cx <= width:
        raise CalibrationFileError(f"cx: {cx} is outside the image (0..{width})")
    if not 0.0 <= cy <= height:
        raise CalibrationFileError(f"cy: {cy} is outside the image (0..{height})")
    dist = data["dist"]
    if not isinstance(dist, list) or len(dist) not in (4, 5, 8, 12, 14):
        raise CalibrationFileError(f"dist: expected a list of 4, 5, 8, 12 or 14 numbers (k1, k2, p1, p2[, k3, ...]), got {dist!r}")
    for k, v in enumerate(dist):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise CalibrationFileError(f"dist[{k}]: expected a finite number, got {v!r}")
    if "rms_px" in data and _float(data, "rms_px") < 0:
        raise CalibrationFileError(f"rms_px: expected a non-negative error, got {data['rms_px']!r}")
    if "views" in data:
        _int(data, "views", minimum=0)
    if "date" in data and not isinstance(data["date"], (str, _dt.date, _dt.datetime)):
        raise CalibrationFileError(f"date: expected a date or a string, got {data['date']!r}")
    if "board" in data:
        if not isinstance(data["board"], Mapping):
            raise CalibrationFileError(f"board: expected a table, got {data['board']!r}")
        try:
            CalibrationBoard.from_dict(data["board"])
        except (TypeError, ValueError) as exc:
            raise CalibrationFileError(f"board.{exc}") from None
    return replace(base or nominal_camera(), width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy,
                   dist=tuple(float(v) for v in dist))


def _float(data: Mapping[str, Any], key: str) -> float:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibrationFileError(f"{key}: expected a finite number, got {v!r}")
    return float(v)


def _int(data: Mapping[str, Any], key: str, minimum: int) -> int:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise CalibrationFileError(f"{key}: expected an integer of at least {minimum}, got {v!r}")
    return v


# command line -----------------------------------------------------------------------------


def load_frames(directory: str | Path) -> tuple[list[np.ndarray], list[str]]:
    """Greyscale frames of every PNG/JPEG file in ``directory`` (sorted by name), and the names."""
    directory = Path(directory)
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: not a directory")
    paths = sorted(p for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not paths:
        raise CalibrationError(f"{directory}: no PNG or JPEG frames")
    frames = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{p}: not a readable image")
        frames.append(img)
    return frames, [p.name for p in paths]


def calibrate_from_frames(frames: Iterable[np.ndarray], board: CalibrationBoard, out: str | Path, *,
                          names: Sequence[str] | None = None, min_views: int = MIN_VIEWS,
                          echo: Callable[[str], None] = print) -> CalibrationResult:
    """Calibrate, write ``out`` and report: the part of ``pcm calibrate`` that any frame source can call.

    Raises CalibrationError (nothing written) if the frames do not give a calibration.
    """
    frames = list(frames)
    names = list(names) if names is not None else [f"frame {i}" for i in range(len(frames))]
    if len(names) != len(frames):
        raise ValueError(f"names: {len(names)} names for {len(frames)} frames")
    result = calibrate(frames, board, min_views=min_views)
    save_calibration(out, result)
    for line in summary(result, names):
        echo(line)
    echo(f"wrote {out}")
    return result


def summary(result: CalibrationResult, names: Sequence[str]) -> list[str]:
    """What a person needs to judge the calibration, and what to do if it is poor."""
    r = result
    sfx, sfy, scx, scy = r.sigma
    lines = [
        f"board: {r.board.describe()}",
        f"used {r.n_views} of {r.n_views + len(r.skipped)} frames ({r.width}x{r.height})",
        *(f"  skipped {names[i]}: {why}" for i, why in r.skipped),
        f"fx {r.fx:.2f} +- {sfx:.2f}  fy {r.fy:.2f} +- {sfy:.2f}  cx {r.cx:.2f} +- {scx:.2f}  cy {r.cy:.2f} +- {scy:.2f} px"
        f"  (horizontal field of view {r.hfov_deg:.1f} deg)",
        "dist k1 {:.4f}  k2 {:.4f}  p1 {:.5f}  p2 {:.5f}  k3 {:.4f}".format(*(list(r.dist) + [0.0] * 5)[:5]),
    ]
    worst = sorted(zip(r.per_view_px, r.views), reverse=True)[:3]
    lines.append(f"RMS reprojection error {r.rms_px:.3f} px; worst views: "
                 + ", ".join(f"{names[i]} {e:.3f}" for e, i in worst))
    if r.rms_px > 1.0:
        lines.append("warning: RMS above 1 px: look for blurred frames (remove the worst views) or a board that is not flat")
    if max(sfx / r.fx, sfy / r.fy) > 0.01:
        lines.append("warning: the focal length is uncertain by over 1 %: add views with the board tilted 30-45 degrees")
    if r.coverage < 0.75:
        lines.append(f"warning: the corners cover {r.coverage:.0%} of the image: add views with the board near the "
                     "image's edges and corners (distortion is only measured where corners were seen)")
    return lines


def capture_frames(address: str, board: CalibrationBoard, n: int, interval_s: float,
                   timeout_s: float | None = None, echo=print) -> list[np.ndarray]:
    """``n`` frames from a robot's camera in which the board is seen, at least ``interval_s`` apart.

    A frame is kept only if the board's corners are found in it (at least
    ``MIN_CORNERS``), so a person moving the board sees each capture counted.
    """
    import threading
    import time

    from .robot import PycozmoRobot, parse_address

    robot = PycozmoRobot(parse_address(address))
    latest: list[np.ndarray] = []
    got = threading.Event()

    def on_frame(frame, *_):
        latest[:] = [frame]
        got.set()

    robot.on_frame(on_frame)
    kept: list[np.ndarray] = []
    end = time.monotonic() + (timeout_s if timeout_s is not None else max(60.0, 10 * n * interval_s))
    last = -math.inf
    try:
        while len(kept) < n:
            if time.monotonic() > end:
                raise TimeoutError(f"only {len(kept)} of {n} frames showed the board")
            if not got.wait(1.0):
                continue
            got.clear()
            if time.monotonic() - last < interval_s:
                continue
            frame = latest[0]
            corners, _ = detect_board(frame, board)
            if corners is None or len(corners) < MIN_CORNERS:
                continue
            kept.append(frame)
            last = time.monotonic()
            echo(f"frame {len(kept)}/{n}: {len(corners)} corners")
    finally:
        robot.close()
    return kept


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``pcm calibrate`` on the CLI's subparsers (sets ``func=run``)."""
    d = DEFAULT_BOARD
    p = subparsers.add_parser(
        "calibrate", help="camera intrinsics from frames of a printed ChArUco board (and the board to print)",
        description="Print the board with --board-out, take 20-25 frames of it with the robot's camera, "
                    "then estimate the intrinsics with --images.")
    p.add_argument("--images", metavar="DIR", help="a folder of PNG/JPEG frames of the board, from the robot's camera")
    p.add_argument("--robot", metavar="HOST:PORT",
                   help="take the frames from this Cozmo's camera (pycozmo), one every --interval seconds")
    p.add_argument("--frames", type=int, default=25, help="with --robot: frames to keep (default: %(default)s)")
    p.add_argument("--interval", type=float, default=1.0,
                   help="with --robot: seconds between kept frames, to move the board (default: %(default)s)")
    p.add_argument("--save-frames", metavar="DIR", help="with --robot: also write the kept frames here")
    p.add_argument("--out", default="camera.toml", help="calibration file to write (default: %(default)s)")
    p.add_argument("--board-out", metavar="PNG", help="write the board as a printable PNG")
    p.add_argument("--dpi", type=int, default=300, help="resolution of --board-out (default: %(default)s)")
    p.add_argument("--squares-x", type=int, default=d.squares_x, help="board squares across (default: %(default)s)")
    p.add_argument("--squares-y", type=int, default=d.squares_y, help="board squares down (default: %(default)s)")
    p.add_argument("--square-mm", type=float, default=d.square_m * 1000, help="square side, mm (default: %(default)s)")
    p.add_argument("--marker-mm", type=float, default=d.marker_m * 1000,
                   help="marker side (its black square), mm (default: %(default)s)")
    p.add_argument("--dictionary", default=d.dictionary, help="ArUco dictionary (default: %(default)s)")
    p.add_argument("--min-views", type=int, default=MIN_VIEWS,
                   help="fewest usable frames accepted (default: %(default)s)")
    p.set_defaults(func=run)
    return p


def board_from_args(args: argparse.Namespace) -> CalibrationBoard:
    return CalibrationBoard(args.squares_x, args.squares_y, args.square_mm / 1000.0, args.marker_mm / 1000.0,
                            args.dictionary)


def run(args: argparse.Namespace) -> int:
    """``pcm calibrate``: 0 done, 1 the frames gave no calibration, 2 bad arguments or files."""
    try:
        board = board_from_args(args)
    except ValueError as exc:
        print(f"error: board: {exc}", file=sys.stderr)
        return 2
    if not args.board_out and not args.images and not getattr(args, "robot", None):
        print("error: nothing to do: give --board-out PNG to print the board, --images DIR or --robot HOST:PORT "
              "to calibrate", file=sys.stderr)
        return 2
    if getattr(args, "robot", None) and args.images:
        print("error: give --images or --robot, not both", file=sys.stderr)
        return 2
    if args.board_out:
        try:
            path = save_board_image(args.board_out, board, args.dpi)
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        w, h = board.size_m
        print(f"{path}: {board.describe()}; print at 100 % ({args.dpi} dpi), glue it flat")
        if w + 0.02 > A4_M[0] or h + 0.02 > A4_M[1]:
            print(f"warning: {w * 1000:.0f} x {h * 1000:.0f} mm plus margins does not fit on an A4 page")
    if getattr(args, "robot", None):
        try:
            frames = capture_frames(args.robot, board, args.frames, args.interval)
        except (ValueError, OSError, TimeoutError) as exc:
            print(f"error: --robot {args.robot}: {exc}", file=sys.stderr)
            return 2
        names = [f"robot-{i:02d}" for i in range(len(frames))]
        if args.save_frames:
            Path(args.save_frames).mkdir(parents=True, exist_ok=True)
            for name, f in zip(names, frames):
                cv2.imwrite(str(Path(args.save_frames) / f"{name}.png"), f)
        try:
            calibrate_from_frames(frames, board, args.out, names=names, min_views=args.min_views)
        except CalibrationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        return 0
    if args.images:
        try:
            frames, names = load_frames(args.images)
        except CalibrationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        try:
            calibrate_from_frames(frames, board, args.out, names=names, min_views=args.min_views)
        except CalibrationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:
            print(f"error: {args.out}: {exc}", file=sys.stderr)
            return 2
    return 0
