"""The printed markers: each PNG carries its dpi, its labels stay out of the quiet zone, and the
labelled sheet, printed and seen again, is detected as its marker by OpenCV's real ArUco detector."""

from __future__ import annotations

import cv2
import numpy as np
from PIL import Image

from services.cozmo_gateway.calibration.png import INCH_M
from services.cozmo_gateway.marker_print import marker_labels, write_markers
from services.cozmo_gateway.markers import MarkerMap
from services.cozmo_gateway.robots_file import DEFAULT_ARENA

EXAMPLE = "services/cozmo_gateway/marker_map.example.toml"


def test_each_labelled_png_carries_its_dpi_and_detects_as_its_marker(tmp_path):
    marker_map = MarkerMap.from_toml(EXAMPLE)
    lines = write_markers(marker_map, tmp_path, dpi=200)
    assert len(lines) == len(marker_map)
    detector = cv2.aruco.ArucoDetector(marker_map.dictionary, cv2.aruco.DetectorParameters())
    for m, line in zip(marker_map, lines):
        path = tmp_path / f"marker_{m.marker_id:03d}.png"
        with Image.open(path) as im:
            assert np.allclose(im.info["dpi"], (200, 200), atol=0.01), im.info
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        side = int(round(m.side_m / INCH_M * 200))
        # the square's printed size is the map's side at that dpi, and the sheet is labelled
        assert img.shape[1] == side + 2 * (side // 4) and img.shape[0] > img.shape[1]
        assert f"z = {float(m.centre[2]):.3f} m" in line
        # as a camera would see the printout: smaller, blurred, a little noisy
        seen = cv2.GaussianBlur(cv2.resize(img, None, fx=0.3, fy=0.3, interpolation=cv2.INTER_AREA), (3, 3), 0)
        seen = np.clip(seen + np.random.default_rng(m.marker_id).normal(0, 4, seen.shape), 0, 255).astype(np.uint8)
        corners, ids, _ = detector.detectMarkers(seen)
        assert ids is not None and ids.ravel().tolist() == [m.marker_id], (m.marker_id, ids)
        # its top-left corner is the square's: the labels were not taken for part of the marker
        band = max(12, side // 5)
        tl = corners[0].reshape(4, 2)[0] / 0.3
        assert np.allclose(tl, (side // 4, band + side // 4), atol=4), tl


def test_the_labels_stay_outside_the_quiet_zone_and_say_the_up_edge_and_the_map_position(tmp_path):
    marker_map = MarkerMap.from_toml(DEFAULT_ARENA)
    m = next(iter(marker_map))
    write_markers(marker_map, tmp_path, dpi=300)
    img = cv2.imread(str(tmp_path / f"marker_{m.marker_id:03d}.png"), cv2.IMREAD_GRAYSCALE)
    side = int(round(m.side_m / INCH_M * 300))
    quiet, band = side // 4, max(12, side // 5)
    square = img[band: band + side + 2 * quiet]
    ring = square.copy()
    ring[quiet: quiet + side, quiet: quiet + side] = 255
    assert ring.min() == 255  # the quiet zone is white all round
    assert img[:band].min() < 128 and img[band + side + 2 * quiet:].min() < 128  # text above and below
    top, first, second = marker_labels(m, marker_map.dictionary_name)
    x, y, z = m.centre
    assert top == "^  THIS EDGE UP  ^" and first.startswith(f"id {m.marker_id}   DICT_4X4_50   60.0 mm")
    assert f"x {x:+.3f}" in second and f"y {y:+.3f}" in second and f"z {z:.3f} m" in second
