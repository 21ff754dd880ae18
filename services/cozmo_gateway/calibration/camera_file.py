"""The calibration file (TOML): written by ``pcm calibrate``, read by the gateway; a bad field is named."""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import tomli_w

from ...runtime.toml_file import load_toml
from ..geometry import CameraModel
from .board import CalibrationBoard
from .solve import CalibrationError, CalibrationResult

HEADER = """\
# Intrinsics of one Cozmo camera, from `pcm calibrate` (a ChArUco board, OpenCV's calibrateCamera).
# Pixels; OpenCV's pinhole model, dist = [k1, k2, p1, p2, k3].  rms_px: RMS reprojection error per
# board corner over the views used (sub-pixel is good).
"""


class CalibrationFileError(ValueError):
    """A calibration file that cannot be trusted; the message names the file and the field."""


_REQUIRED = ("width", "height", "fx", "fy", "cx", "cy", "dist")
_OPTIONAL = ("rms_px", "views", "date", "board")


def save_calibration(path: str | Path, result: CalibrationResult) -> Path:
    """Write the calibration as TOML (the format ``load_camera`` reads)."""
    path = Path(path)
    b = result.board

    def num(v: float) -> float:
        if not math.isfinite(v):
            raise CalibrationError(f"cannot save a non-finite value {v!r}")
        return float(v)

    data = {
        "width": int(result.width), "height": int(result.height),
        "fx": num(result.fx), "fy": num(result.fy), "cx": num(result.cx), "cy": num(result.cy),
        "dist": [num(v) for v in result.dist],
        "rms_px": num(result.rms_px), "views": result.n_views, "date": str(result.date),
        "board": {"squares_x": b.squares_x, "squares_y": b.squares_y, "square_m": num(b.square_m),
                  "marker_m": num(b.marker_m), "dictionary": b.dictionary},
    }
    path.write_text(HEADER + tomli_w.dumps(data), encoding="utf-8")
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
    return load_toml(path, lambda data: camera_from_dict(data, base), CalibrationFileError, "calibration file",
                     missing="write one with `pcm calibrate`, or give none for Cozmo's nominal intrinsics")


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
