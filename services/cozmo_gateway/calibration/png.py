"""The dpi of a PNG: a pHYs chunk patched into OpenCV's output (OpenCV writes none), so that
printing at 100 % gives the size the image was drawn for."""

from __future__ import annotations

import struct
import zlib

INCH_M = 0.0254


def with_png_dpi(png: bytes, dpi: int) -> bytes:
    """Insert a pHYs chunk (pixels per metre) after IHDR; OpenCV writes none."""
    ppm = int(round(dpi / INCH_M))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_of_ihdr = 8 + 4 + 4 + 13 + 4
    return png[:end_of_ihdr] + chunk + png[end_of_ihdr:]
