"""robots.toml: which bodies of a run are physical robots, and how to reach each.

    [robots.cozmo1]
    body = "agent1"                 # the scenario entity this robot embodies
    address = "172.31.1.1:5551"     # pycozmo's robot address (Cozmo's own access point)
    marker_map = "arena.toml"       # relative paths are relative to this file
    camera = "camera.toml"          # from `pcm calibrate`; Cozmo's nominal intrinsics if absent
    head_deg = 0.0                  # head angle while driving (markers at camera height)
    fake = false                    # true: start a simulated Cozmo on loopback at the body's start pose
    seed = 0                        # the simulated Cozmo's slip and camera noise
    external = false                # true: its gateway runs on another machine; the run waits for it

    [router]                        # optional: where a launched run's embedded router listens
    listen = "tcp/0.0.0.0:7447"     # default: a free loopback port (only this machine's processes)

A bad field is named with the robot it belongs to.  A router listening beyond loopback lets any
machine that reaches it try to join the bus: what keeps them out is the run's credentials (each
service's own user and password, drawn for that run), which is why an external gateway is given
its credentials file by hand (docs/robots.md, "Two robots, two machines").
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
    external: bool = Field(False, description="its gateway is started on another machine, not by the launcher")


class RouterDef(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    listen: str = Field(pattern=r"^tcp/[^:/\s]+:[0-9]{1,5}$",
                        description="tcp/HOST:PORT the embedded router listens on")


def load_robots(path: str | Path) -> dict[str, RobotDef]:
    """Robots by name; ``body`` values are unique."""
    path = Path(path)
    data = read_toml(path, RobotsFileError, "robots file")
    extra = set(data) - {"robots", "router"}
    if extra:
        raise RobotsFileError(f"{path}: unknown table(s) {sorted(extra)}; expected [robots.NAME] and [router]")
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
            raise field_error(path, f"robots.{name}", exc) from None
        if ":" not in robots[name].address:
            raise RobotsFileError(f"{path}: robots.{name}.address: expected HOST:PORT")
        r = robots[name]
        if r.external and r.fake and r.address.endswith(":0"):
            raise RobotsFileError(f"{path}: robots.{name}.address: an external gateway must be told the simulated "
                                  "robot's port: give HOST:PORT with a port, not 0")
    bodies = [r.body for r in robots.values()]
    dup = sorted({b for b in bodies if bodies.count(b) > 1})
    if dup:
        raise RobotsFileError(f"{path}: body {dup[0]!r} has more than one robot")
    if not robots:
        raise RobotsFileError(f"{path}: no [robots.NAME] table")
    router_listen(path, data)
    return robots


def router_listen(path: str | Path | None, data: dict | None = None) -> str | None:
    """The ``[router] listen`` endpoint of the robots file at ``path`` (``data``: its tables, if read
    already); None when it names none (or there is no file): the embedded router stays on loopback."""
    if path is None:
        return None
    data = read_toml(path, RobotsFileError, "robots file") if data is None else data
    table = data.get("router")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise RobotsFileError(f"{path}: router: expected a table")
    try:
        return RouterDef(**table).listen
    except ValidationError as exc:
        raise field_error(path, "router", exc) from None


def field_error(path: str | Path, table: str, exc: ValidationError) -> RobotsFileError:
    """The one line of a table's first bad field: 'FILE: TABLE.FIELD: PROBLEM'."""
    first = exc.errors()[0]
    loc = ".".join(str(x) for x in first["loc"])
    return RobotsFileError(f"{path}: {table}.{loc}: {first['msg']}")
