"""The ChArUco calibration board: its definition, its printable image, and finding its corners in a frame."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..markers import DEFAULT_DICTIONARY, MarkerMapError, aruco_dictionary, dictionary_size
from .png import INCH_M, draw_caption, write_png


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

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "CalibrationBoard":
        known = {f for f in cls.__dataclass_fields__}
        for key in data:
            if key not in known:
                raise ValueError(f"{key}: unknown field (expected one of {sorted(known)})")
        return cls(**dict(data))


DEFAULT_BOARD = CalibrationBoard()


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
        draw_caption(img, text, margin, bh + margin + margin // 2, 0.35 * margin, bw)
    return img


def save_board_image(path: str | Path, board: CalibrationBoard = DEFAULT_BOARD, dpi: int = 300,
                     margin_m: float = 0.01) -> Path:
    """Write ``board_image`` as a PNG that carries its dpi, so that printing at 100 % gives the right size."""
    return write_png(path, board_image(board, dpi, margin_m), dpi)


def detect_board(frame: np.ndarray, board: CalibrationBoard = DEFAULT_BOARD,
                 detector: cv2.aruco.CharucoDetector | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) ChArUco corners and their (N,) ids found in ``frame`` (empty arrays if none)."""
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    corners, ids, _, _ = (detector or board.detector()).detectBoard(frame)
    if ids is None or len(ids) == 0:
        return np.empty((0, 2)), np.empty(0, dtype=int)
    return corners.reshape(-1, 2).astype(float), ids.ravel().astype(int)
