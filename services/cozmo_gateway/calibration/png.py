"""A printed sheet (the calibration board, a marker): its dpi in the PNG, as a pHYs chunk patched into
OpenCV's output (OpenCV writes none), so that printing at 100 % gives the size the image was drawn for;
and a line of text in its margin."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

INCH_M = 0.0254


def with_png_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk (pixels per metre) after IHDR; OpenCV writes none."""
    ppm = int(round(dpi / INCH_M))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_ihdr = 8 + 4 + 4 + 13 + 4
    return png[:end_of_ihdr] + chunk + png[end_of_ihdr:]


def write_png(path: str | Path, img: np.ndarray, dpi: int) -> Path:
    """Write ``img`` as a PNG that carries its dpi."""
    path = Path(path)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(with_png_dpi(buf.tobytes(), dpi))
    return path


def draw_caption(img: np.ndarray, text: str, left: int, centre_y: int, height: float, max_width: int) -> None:
    """Black ``text`` on ``img``, about ``height`` pixels tall (smaller if it would be wider than
    ``max_width``), starting at ``left`` and centred on the row ``centre_y``."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = height / cv2.getTextSize(text, font, 1.0, 1)[0][1]
    (tw, th), _ = cv2.getTextSize(text, font, scale, 1)
    if tw > max_width:
        scale *= max_width / tw
        (tw, th), _ = cv2.getTextSize(text, font, scale, 1)
    cv2.putText(img, text, (left, centre_y + th // 2), font, scale, 0, max(1, int(round(scale * 1.5))), cv2.LINE_AA)
