"""Frames of the board to calibrate on: a folder of image files, or a robot's camera."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from .board import CalibrationBoard, detect_board
from .solve import MIN_CORNERS, CalibrationError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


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


def capture_frames(address: str, board: CalibrationBoard, n: int, interval_s: float,
                   timeout_s: float | None = None, echo=print) -> list[np.ndarray]:
    """``n`` frames from a robot's camera in which the board is seen, at least ``interval_s`` apart.

    A frame is kept only if the board's corners are found in it (at least
    ``MIN_CORNERS``), so a person moving the board sees each capture counted.
    """
    import threading
    import time

    from ..robot import PycozmoRobot, parse_address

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
