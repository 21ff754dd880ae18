"""Cost of localising one camera frame, against the time the robot gives us for it.

Cozmo streams about 15 frames a second, so a gateway has about 66 ms per frame.
This times, on rendered 320x240 JPEG-50 frames of the default arena at random
poses, marker detection alone and the whole fix (detection, joint solve,
floor-constrained refinement), and the camera decoding of the robot's own
encoding (``minigray``) that precedes them.  Prints one JSON line last:
medians in ms and the share of the frame budget the fix takes.

    .venv/bin/python benchmarks/bench_localisation.py [--frames 200]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.cozmo_gateway.geometry import CameraModel, Pose2D  # noqa: E402
from services.cozmo_gateway.localisation import Localiser  # noqa: E402
from services.cozmo_gateway.markers import MarkerMap  # noqa: E402
from services.cozmo_gateway.robots_file import DEFAULT_ARENA  # noqa: E402
from services.cozmo_gateway.sim import minigray  # noqa: E402
from services.cozmo_gateway.sim.camera import SimCamera  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    arena = MarkerMap.from_toml(DEFAULT_ARENA)
    cam, loc = SimCamera(), Localiser(CameraModel(), arena)
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(args.frames):
        pose = Pose2D(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi))
        frames.append((pose, minigray.encode(cam.render(arena, pose, 0.0, rng, jpeg_quality=None))))
    decode, detect, fix, errors = [], [], [], []
    for pose, mini in frames:
        t0 = time.perf_counter()
        img = minigray.decode(mini)
        t1 = time.perf_counter()
        loc.detect(img)
        t2 = time.perf_counter()
        f = loc.locate(img, 0.0)
        t3 = time.perf_counter()
        decode.append(t1 - t0)
        detect.append(t2 - t1)
        fix.append(t3 - t2)
        if f is not None and f.quality != "weak":
            errors.append(math.hypot(f.pose.x - pose.x, f.pose.y - pose.y))
    ms = lambda v: round(1000 * statistics.median(v), 3)  # noqa: E731
    print(json.dumps({"frames": args.frames, "decode_ms_median": ms(decode), "detect_ms_median": ms(detect),
                      "fix_ms_median": ms(fix), "fix_ms_p95": round(1000 * float(np.percentile(fix, 95)), 3),
                      "share_of_15fps_budget": round(statistics.median(fix) / (1 / 15), 4),
                      "trusted_fixes": len(errors), "error_mm_median": round(1000 * statistics.median(errors), 2)}))


if __name__ == "__main__":
    main()
