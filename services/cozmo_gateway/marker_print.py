"""The printed markers of a marker map (``pcm markers``): one PNG per marker, ready to put up.

Each sheet is the black square at its side in the map, inside a white quiet
zone of a quarter of the side (the detector needs the contrast), and outside
that zone two bands of text: above, which edge goes up (the marker frame's +y,
up for a marker standing on a wall), below, the marker's id, its dictionary,
its side and where the map puts it (the centre's x, y, z and the way its face
looks).  The PNG carries its dpi, so that a print dialog at 100 % keeps the
size; the text stays out of the quiet zone, so the printed sheet detects as the
bare marker does.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from .calibration.png import INCH_M, draw_caption, write_png
from .markers import MarkerMap, MarkerPose, marker_image


def marker_labels(marker: MarkerPose, dictionary: str) -> tuple[str, str, str]:
    """The text above the marker (its up edge) and the two lines below (id, dictionary and side; where
    the map puts its centre and the way its face looks)."""
    x, y, z = (float(v) for v in marker.centre)
    up, normal = marker.transform[:3, 1], marker.normal
    if abs(float(normal[2])) < 1e-6 and float(up[2]) > 0.999:
        top = "^  THIS EDGE UP  ^"
        facing = f"face looks {math.degrees(math.atan2(float(normal[1]), float(normal[0]))):.0f} deg"
    else:
        top = "^  THIS EDGE TOWARD ({:+.2f}, {:+.2f}, {:+.2f})  ^".format(*(float(v) for v in up))
        facing = "face looks ({:+.2f}, {:+.2f}, {:+.2f})".format(*(float(v) for v in normal))
    return (top, f"id {marker.marker_id}   {dictionary}   {1000 * marker.side_m:.1f} mm",
            f"centre x {x:+.3f}  y {y:+.3f}  z {z:.3f} m;  {facing}")


def marker_sheet(marker: MarkerPose, dictionary: str, dpi: int) -> np.ndarray:
    """uint8 image of ``marker`` for printing at ``dpi``: the square, its quiet zone, the labels."""
    side_px = int(round(marker.side_m / INCH_M * dpi))
    quiet = max(1, side_px // 4)
    img = marker_image(dictionary, marker.marker_id, side_px, quiet_zone_px=quiet)
    band = max(12, side_px // 5)  # the labels' bands, outside the quiet zone: one above, two lines below
    sheet = cv2.copyMakeBorder(img, band, 2 * band, 0, 0, cv2.BORDER_CONSTANT, value=255)
    left = max(1, quiet // 4)
    rows = (band // 2, img.shape[0] + band + band // 2, img.shape[0] + 2 * band + band // 3)
    for text, centre_y in zip(marker_labels(marker, dictionary), rows):
        draw_caption(sheet, text, left, centre_y, 0.4 * band, sheet.shape[1] - 2 * left)
    return sheet


def write_markers(marker_map: MarkerMap, out: str | Path, dpi: int = 300) -> list[str]:
    """One labelled PNG per marker of ``marker_map`` in ``out`` (``marker_NNN.png``): a line for each."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = []
    for m in marker_map:
        path = write_png(out / f"marker_{m.marker_id:03d}.png", marker_sheet(m, marker_map.dictionary_name, dpi), dpi)
        lines.append(f"{path}: print at 100 % ({dpi} dpi), black square {m.side_m * 1000:.1f} mm; "
                     f"mount its centre at z = {float(m.centre[2]):.3f} m, the labelled top edge up")
    return lines
