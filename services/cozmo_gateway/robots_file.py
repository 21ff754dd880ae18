"""robots.toml: which bodies of a run are physical robots, and how to reach each.

    [robots.cozmo1]
    body = "agent1"                 # the scenario entity this robot embodies
    address = "172.31.1.1:5551"     # pycozmo's robot address (Cozmo's own access point)
    marker_map = "arena.toml"       # relative paths are relative to this file
    camera = "camera.toml"          # from `pcm calibrate`; Cozmo's nominal intrinsics if absent
    head_deg = 0.0                  # head angle while driving (markers at camera height)
    fake = false                    # true: start a simulated Cozmo on loopback at the body's start pose
    seed = 0                        # the simulated Cozmo's slip and camera noise

A bad field is named with the robot it belongs to.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..runtime.toml_file import read_toml

DEFAULT_ARENA = Path(__file__).with_name("arena.toml")


class RobotsFileError(ValueError):
    pass


class RobotDef(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    body: str = Field(min_length=1)
    address: str = Field("127.0.0.1:0", description="HOST:PORT; port 0 with fake = true: any free port")
    marker_map: Path = DEFAULT_ARENA
    camera: Path | None = None
    head_deg: float = Field(0.0, ge=-25.0, le=44.5)
    fake: bool = False
    seed: int = 0
    pose_hz: float = Field(10.0, gt=0.0, le=100.0)


def load_robots(path: str | Path) -> dict[str, RobotDef]:
    """Robots by name; ``body`` values are unique."""
    path = Path(path)
    data = read_toml(path, RobotsFileError, "robots file")
    extra = set(data) - {"robots"}
    if extra:
        raise RobotsFileError(f"{path}: unknown table(s) {sorted(extra)}; expected [robots.NAME]")
    robots: dict[str, RobotDef] = {}
    for name, entry in (data.get("robots") or {}).items():
        if not isinstance(entry, dict):
            raise RobotsFileError(f"{path}: robots.{name}: expected a table")
        entry = dict(entry)
        for key in ("marker_map", "camera"):
            if key in entry and isinstance(entry[key], str):
                p = Path(entry[key])
                entry[key] = p if p.is_absolute() else (path.parent / p)
        try:
            robots[name] = RobotDef(name=name, **entry)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(x) for x in first["loc"])
            raise RobotsFileError(f"{path}: robots.{name}.{loc}: {first['msg']}") from None
        if ":" not in robots[name].address:
            raise RobotsFileError(f"{path}: robots.{name}.address: expected HOST:PORT")
    bodies = [r.body for r in robots.values()]
    dup = sorted({b for b in bodies if bodies.count(b) > 1})
    if dup:
        raise RobotsFileError(f"{path}: body {dup[0]!r} has more than one robot")
    if not robots:
        raise RobotsFileError(f"{path}: no [robots.NAME] table")
    return robots
