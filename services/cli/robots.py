"""``pcm markers`` and ``pcm calibrate``: the printed ArUco markers of a marker map and a camera's intrinsics
(services/cozmo_gateway, docs/robots.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import COUNT, extra_present


def cmd_markers(args: argparse.Namespace) -> int:
    """Printable PNGs of every marker of a map, at a given resolution, with their white margin."""
    import cv2

    from ..cozmo_gateway.markers import MarkerMap, MarkerMapError, marker_image

    try:
        marker_map = MarkerMap.from_toml(args.map)
    except MarkerMapError as exc:  # the file, the field and the problem (a missing file too)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for m in marker_map:
        side_px = int(round(m.side_m / 0.0254 * args.dpi))
        img = marker_image(marker_map.dictionary, m.marker_id, side_px, quiet_zone_px=max(1, side_px // 4))
        path = out / f"marker_{m.marker_id:03d}.png"
        cv2.imwrite(str(path), img)
        print(f"{path}: print at {args.dpi} dpi, black square {m.side_m * 1000:.1f} mm")
    return 0


def add_markers(sub: argparse._SubParsersAction) -> None:
    """``pcm markers``."""
    mk = sub.add_parser("markers", help="printable images of the ArUco markers of a marker map")
    mk.add_argument("map", help="a marker map TOML (see services/cozmo_gateway/marker_map.example.toml)")
    mk.add_argument("--out", required=True, help="directory for the PNGs, one per marker")
    mk.add_argument("--dpi", type=COUNT, default=300, help="the printer's resolution: sets each PNG's pixels")
    mk.set_defaults(func=cmd_markers)


def add_calibrate(sub: argparse._SubParsersAction) -> None:
    """``pcm calibrate`` (its options are declared by services/cozmo_gateway/calibration); frames taken from a
    robot (``--robot``) need the cozmo extra, checked before anything starts."""
    from ..cozmo_gateway import calibration

    p = calibration.add_parser(sub)
    calibrate = p.get_default("func")

    def checked(args: argparse.Namespace) -> int:
        if args.robot and not extra_present("cozmo", "pcm calibrate --robot"):
            return 2
        return calibrate(args)

    p.set_defaults(func=checked)
