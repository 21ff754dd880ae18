"""Cozmo's own camera encoding ('JPEGMinimizedGray'), both ways.

The robot streams greyscale frames as the entropy-coded scan of a baseline
JPEG with the headers stripped and the 0xFF byte-stuffing removed; the engine
(pycozmo's ``camera.minigray_to_jpeg``) puts back a fixed header: quality-50
standard luminance table, standard Huffman tables, one component.  A libjpeg
encoder at quality 50 writes exactly those tables, so its scan, unstuffed, is
what the robot sends.
"""

from __future__ import annotations

import cv2
import numpy as np

QUALITY = 50  # the only quality the fixed header's table decodes right


def _scan(jpeg: bytes) -> bytes:
    """The entropy-coded segment of a baseline JPEG (after SOS, before EOI)."""
    i = 2
    while i < len(jpeg):
        if jpeg[i] != 0xFF:
            raise ValueError("not a JPEG segment boundary")
        marker = jpeg[i + 1]
        length = int.from_bytes(jpeg[i + 2: i + 4], "big")
        if marker == 0xDD:
            raise ValueError("restart intervals are not part of Cozmo's encoding")
        if marker == 0xDA:
            start = i + 2 + length
            end = jpeg.rindex(b"\xff\xd9")
            return jpeg[start:end]
        i += 2 + length
    raise ValueError("no scan in JPEG")


def encode(gray: np.ndarray) -> bytes:
    """uint8 (H, W) frame -> minimized-gray bytes (first byte 0: not colour)."""
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError("expected a uint8 greyscale frame")
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 0])
    if not ok:
        raise ValueError("JPEG encoding failed")
    scan = _scan(buf.tobytes()).replace(b"\xff\x00", b"\xff")
    return b"\x00" + scan


def decode(mini: bytes, width: int = 320, height: int = 240) -> np.ndarray:
    """Minimized-gray bytes -> uint8 (H, W), re-stuffing into a header of our own libjpeg."""
    ok, buf = cv2.imencode(".jpg", np.zeros((height, width), np.uint8),
                           [cv2.IMWRITE_JPEG_QUALITY, QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 0])
    head = buf.tobytes()
    sos = head.index(b"\xff\xda")
    header = head[: sos + 2 + int.from_bytes(head[sos + 2: sos + 4], "big")]
    body = bytes(mini[1:]).rstrip(b"\xff").replace(b"\xff", b"\xff\x00")
    img = cv2.imdecode(np.frombuffer(header + body + b"\xff\xd9", np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("undecodable minimized-gray frame")
    return img
