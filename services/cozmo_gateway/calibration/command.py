"""``pcm calibrate``: its arguments, and the command that prints the board, takes or reads the frames,
calibrates, writes the file and reports."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np

from .board import DEFAULT_BOARD, CalibrationBoard, save_board_image
from .camera_file import save_calibration
from .capture import capture_frames, load_frames
from .solve import MIN_VIEWS, CalibrationError, CalibrationResult, calibrate

A4_M = (0.210, 0.297)


def calibrate_from_frames(frames: Iterable[np.ndarray], board: CalibrationBoard, out: str | Path, *,
                          names: Sequence[str] | None = None, min_views: int = MIN_VIEWS,
                          echo: Callable[[str], None] = print) -> CalibrationResult:
    """Calibrate, write ``out`` and report: the part of ``pcm calibrate`` that any frame source can call.

    Raises CalibrationError (nothing written) if the frames do not give a calibration.
    """
    frames = list(frames)
    names = list(names) if names is not None else [f"frame {i}" for i in range(len(frames))]
    if len(names) != len(frames):
        raise ValueError(f"names: {len(names)} names for {len(frames)} frames")
    result = calibrate(frames, board, min_views=min_views)
    save_calibration(out, result)
    for line in summary(result, names):
        echo(line)
    echo(f"wrote {out}")
    return result


def summary(result: CalibrationResult, names: Sequence[str]) -> list[str]:
    """What a person needs to judge the calibration, and what to do if it is poor."""
    r = result
    sfx, sfy, scx, scy = r.sigma
    lines = [
        f"board: {r.board.describe()}",
        f"used {r.n_views} of {r.n_views + len(r.skipped)} frames ({r.width}x{r.height})",
        *(f"  skipped {names[i]}: {why}" for i, why in r.skipped),
        f"fx {r.fx:.2f} +- {sfx:.2f}  fy {r.fy:.2f} +- {sfy:.2f}  cx {r.cx:.2f} +- {scx:.2f}  cy {r.cy:.2f} +- {scy:.2f} px"
        f"  (horizontal field of view {r.hfov_deg:.1f} deg)",
        "dist k1 {:.4f}  k2 {:.4f}  p1 {:.5f}  p2 {:.5f}  k3 {:.4f}".format(*(list(r.dist) + [0.0] * 5)[:5]),
    ]
    worst = sorted(zip(r.per_view_px, r.views), reverse=True)[:3]
    lines.append(f"RMS reprojection error {r.rms_px:.3f} px; worst views: "
                 + ", ".join(f"{names[i]} {e:.3f}" for e, i in worst))
    if r.rms_px > 1.0:
        lines.append("warning: RMS above 1 px: look for blurred frames (remove the worst views) or a board that is not flat")
    if max(sfx / r.fx, sfy / r.fy) > 0.01:
        lines.append("warning: the focal length is uncertain by over 1 %: add views with the board tilted 30-45 degrees")
    if r.coverage < 0.75:
        lines.append(f"warning: the corners cover {r.coverage:.0%} of the image: add views with the board near the "
                     "image's edges and corners (distortion is only measured where corners were seen)")
    return lines


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``pcm calibrate`` on the CLI's subparsers (sets ``func=run``)."""
    d = DEFAULT_BOARD
    p = subparsers.add_parser(
        "calibrate", help="camera intrinsics from frames of a printed ChArUco board (and the board to print)",
        description="Print the board with --board-out, take 20-25 frames of it with the robot's camera, "
                    "then estimate the intrinsics with --images.")
    p.add_argument("--images", metavar="DIR", help="a folder of PNG/JPEG frames of the board, from the robot's camera")
    p.add_argument("--robot", metavar="HOST:PORT",
                   help="take the frames from this Cozmo's camera (pycozmo), one every --interval seconds")
    p.add_argument("--frames", type=int, default=25, help="with --robot: frames to keep (default: %(default)s)")
    p.add_argument("--interval", type=float, default=1.0,
                   help="with --robot: seconds between kept frames, to move the board (default: %(default)s)")
    p.add_argument("--save-frames", metavar="DIR", help="with --robot: also write the kept frames here")
    p.add_argument("--out", default="camera.toml", help="calibration file to write (default: %(default)s)")
    p.add_argument("--board-out", metavar="PNG", help="write the board as a printable PNG")
    p.add_argument("--dpi", type=int, default=300, help="resolution of --board-out (default: %(default)s)")
    p.add_argument("--squares-x", type=int, default=d.squares_x, help="board squares across (default: %(default)s)")
    p.add_argument("--squares-y", type=int, default=d.squares_y, help="board squares down (default: %(default)s)")
    p.add_argument("--square-mm", type=float, default=d.square_m * 1000, help="square side, mm (default: %(default)s)")
    p.add_argument("--marker-mm", type=float, default=d.marker_m * 1000,
                   help="marker side (its black square), mm (default: %(default)s)")
    p.add_argument("--dictionary", default=d.dictionary, help="ArUco dictionary (default: %(default)s)")
    p.add_argument("--min-views", type=int, default=MIN_VIEWS,
                   help="fewest usable frames accepted (default: %(default)s)")
    p.set_defaults(func=run)
    return p


def board_from_args(args: argparse.Namespace) -> CalibrationBoard:
    return CalibrationBoard(args.squares_x, args.squares_y, args.square_mm / 1000.0, args.marker_mm / 1000.0,
                            args.dictionary)


def run(args: argparse.Namespace) -> int:
    """``pcm calibrate``: 0 done, 1 the frames gave no calibration, 2 bad arguments or files."""
    try:
        board = board_from_args(args)
    except ValueError as exc:
        print(f"error: board: {exc}", file=sys.stderr)
        return 2
    if not args.board_out and not args.images and not getattr(args, "robot", None):
        print("error: nothing to do: give --board-out PNG to print the board, --images DIR or --robot HOST:PORT "
              "to calibrate", file=sys.stderr)
        return 2
    if getattr(args, "robot", None) and args.images:
        print("error: give --images or --robot, not both", file=sys.stderr)
        return 2
    if args.board_out:
        try:
            path = save_board_image(args.board_out, board, args.dpi)
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        w, h = board.size_m
        print(f"{path}: {board.describe()}; print at 100 % ({args.dpi} dpi), glue it flat")
        if w + 0.02 > A4_M[0] or h + 0.02 > A4_M[1]:
            print(f"warning: {w * 1000:.0f} x {h * 1000:.0f} mm plus margins does not fit on an A4 page")
    if getattr(args, "robot", None):
        try:
            frames = capture_frames(args.robot, board, args.frames, args.interval)
        except (ValueError, OSError, TimeoutError) as exc:
            print(f"error: --robot {args.robot}: {exc}", file=sys.stderr)
            return 2
        names = [f"robot-{i:02d}" for i in range(len(frames))]
        if args.save_frames:
            Path(args.save_frames).mkdir(parents=True, exist_ok=True)
            for name, f in zip(names, frames):
                cv2.imwrite(str(Path(args.save_frames) / f"{name}.png"), f)
        return calibrate_command(frames, names, board, args)
    if args.images:
        try:
            frames, names = load_frames(args.images)
        except CalibrationError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return calibrate_command(frames, names, board, args)
    return 0


def calibrate_command(frames: list[np.ndarray], names: list[str], board: CalibrationBoard,
                      args: argparse.Namespace) -> int:
    """Calibrate from the frames and write ``--out``: 0 done, 1 the frames gave no calibration, 2 ``--out``
    cannot be written."""
    try:
        calibrate_from_frames(frames, board, args.out, names=names, min_views=args.min_views)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {args.out}: {exc}", file=sys.stderr)
        return 2
    return 0
