"""Where to put a robot before a run: its body's start pose, drawn by the scenario for the run's seed.

A run starts from each robot's measured pose, not from the scenario's; a robot
put within ``TOLERANCE_M`` and ``TOLERANCE_DEG`` of its start pose starts the
scene as it was designed (the world says so when one is farther, ``off_placement``).
The pose is that of the robot's centre as ``geometry`` defines it: its head's
pivot, on its midline, ``CameraModel.forward_m`` (2 cm) behind the camera; the
heading is the way it faces, counter-clockwise from the world's X axis.

``python -m services.cozmo_gateway.placement SCENARIO --condition C --seed S
[--robots FILE]`` prints the placements without running anything.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from .geometry import CameraModel

TOLERANCE_M = 0.05  # a placement this close (position) starts the scene as designed
TOLERANCE_DEG = 10.0  # and this close in heading


def placement_line(body: str, pose, robot: str | None = None) -> str:
    """The one line that tells where to put the robot of ``body`` (``pose``: x, y metres, theta radians)."""
    x, y, th = (float(v) for v in pose)
    who = f"{body} ({robot})" if robot else body
    return (f"place {who} at x = {x:+.3f} m, y = {y:+.3f} m, heading {math.degrees(th):+.1f} deg "
            f"(within {100 * TOLERANCE_M:.0f} cm and {TOLERANCE_DEG:.0f} deg; the point is the head's pivot, "
            f"{100 * CameraModel().forward_m:.0f} cm behind the camera)")


def off_placement(measured, placed) -> tuple[float, float] | None:
    """(distance m, heading difference deg) of a measured start pose from its placement, when it is
    outside the tolerance; None when it is within."""
    d = math.hypot(float(measured[0]) - float(placed[0]), float(measured[1]) - float(placed[1]))
    dh = abs(math.degrees(math.remainder(float(measured[2]) - float(placed[2]), 2 * math.pi)))
    return (d, dh) if d > TOLERANCE_M or dh > TOLERANCE_DEG else None


def placements(scenario: str, condition: str | None, seed: int, robots: str | None = None) -> list[str]:
    """The placement line of every physical robot of the run (every agent when no robots file is given),
    from the same setup every process of the run builds (``node.resolve``)."""
    from pcm_lib.scenario import ScenarioError

    from ..runtime.deployment import load_deployed
    from ..runtime.node import RunSpec, physical_robots, resolve

    loaded = load_deployed(scenario, condition)
    condition = condition or next(iter(loaded[0].conditions))
    if condition not in loaded[0].conditions:
        raise ScenarioError(f"{loaded[0].name}: unknown condition {condition!r}; "
                            f"conditions: {', '.join(loaded[0].conditions)}")
    spec = RunSpec(scenario, condition, seed, "placement", Path("."), robots=robots)
    setup, initial, deployment = resolve(spec, loaded)
    agents = list(setup.scene.names[: setup.scene.n_agents])
    if robots is None:
        return [placement_line(a, initial[i]) for i, a in enumerate(agents)]
    return [placement_line(b, initial[agents.index(b)], r.name)
            for b, r in physical_robots(spec, setup, deployment).items() if not r.fake]


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m services.cozmo_gateway.placement",
                                 description="where to put each robot before a run (nothing is run)")
    ap.add_argument("scenario", help="situation1..situation4, crowd, or a scenario TOML file")
    ap.add_argument("--condition", help="default: the scenario's first")
    ap.add_argument("--seed", type=int, default=0, help="the run's seed: it draws the start poses")
    ap.add_argument("--robots", help="robots.toml: only its physical robots (fake ones are placed by the run)")
    args = ap.parse_args(argv)
    try:
        lines = placements(args.scenario, args.condition, args.seed, args.robots)
    except ValueError as exc:  # ScenarioError: the scenario, the condition or the robots file, named
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
