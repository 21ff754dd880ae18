"""``pcm markers`` and ``pcm calibrate``: the printed ArUco markers of a marker map and a camera's intrinsics
(services/cozmo_gateway, docs/robots.md)."""

from __future__ import annotations

import argparse
import sys

from .common import COUNT, extra_present


def cmd_markers(args: argparse.Namespace) -> int:
    """Printable PNGs of every marker of a map at a given resolution: the square in its white quiet zone,
    labelled outside it (id, dictionary, side, where it goes on the map, the up edge), the dpi in the file."""
    from ..cozmo_gateway.marker_print import write_markers
    from ..cozmo_gateway.markers import MarkerMap, MarkerMapError

    try:
        marker_map = MarkerMap.from_toml(args.map)
    except MarkerMapError as exc:  # the file, the field and the problem (a missing file too)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in write_markers(marker_map, args.out, args.dpi):
        print(line)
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
