"""The one contract between processes: versioned message models.

Every message carries its schema name and version, the run id, the tick and its
sender.  Decoding is strict: unknown fields, wrong types, out-of-range values,
another schema or a version this build does not read are rejected with
``MessageError``; services count and log rejections and go on.  The key
expressions live in ``topics``.

Versions: a field added with a default raises ``SCHEMA_VERSION`` (what this
build writes) and keeps the older versions in ``READ_VERSIONS`` (a message of
an older build decodes with the new field at its default); an older build
refuses the newer version by its number.  Version 2 added ``WorldState.moves``
and the ``mind_digest`` of ``Diagnostics`` and ``MindMsg``.
"""

from __future__ import annotations

import json
from typing import Annotated, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

SCHEMA_VERSION = 2
READ_VERSIONS = (1, 2)

Finite = Annotated[float, Field(allow_inf_nan=False)]
Pose = tuple[Finite, Finite, Finite]


class MessageError(ValueError):
    """A payload that is not a valid message of the expected schema."""


class Message(BaseModel):
    """Fields common to every message."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    SCHEMA: ClassVar[str] = "pcm.Message"

    schema_name: str = Field(alias="schema")
    version: int
    run_id: str = Field(min_length=1, max_length=128)
    tick: int = Field(ge=-1)
    sender: str = Field(min_length=1, max_length=128)

    @classmethod
    def make(cls, **fields):
        return cls(schema=cls.SCHEMA, version=SCHEMA_VERSION, **fields)

    @field_validator("schema_name")
    @classmethod
    def _schema(cls, v: str) -> str:
        if v != cls.SCHEMA:
            raise ValueError(f"expected schema {cls.SCHEMA!r}, got {v!r}")
        return v

    @field_validator("version")
    @classmethod
    def _version(cls, v: int) -> int:
        if v not in READ_VERSIONS:
            raise ValueError(f"unsupported schema version {v} (this build reads {', '.join(map(str, READ_VERSIONS))})")
        return v

    def encode(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview | str):
        try:
            raw = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
            data = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise MessageError(f"{cls.SCHEMA}: not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise MessageError(f"{cls.SCHEMA}: expected a JSON object")
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(x) for x in first["loc"]) or "(message)"
            raise MessageError(f"{cls.SCHEMA}: {loc}: {first['msg']}") from None

    @classmethod
    def json_schema(cls) -> dict:
        return cls.model_json_schema(by_alias=True)


class SightingMsg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    entity: str | None = None  # None: a look-alike, known by kind and track only
    kind: str | None = None
    track: int | None = Field(None, ge=0)
    pose: Pose


class WorldState(Message):
    """Ground truth at the start of a tick (world -> perception, recorders)."""

    SCHEMA: ClassVar[str] = "pcm.WorldState"
    poses: dict[str, Pose]
    held: list[str] = []
    acted: list[str] = Field(default_factory=list, description="agents whose move of the previous tick arrived")
    moves: dict[str, str] = Field(default_factory=dict,
                                  description="the move the world applied of each agent that acted at the previous "
                                              "tick (version 2; empty in version 1)")
    blocked: list[str] = Field(default_factory=list, description="agents whose previous move was blocked")
    down: list[str] = Field(default_factory=list,
                            description="services the world waited for in vain at the previous tick (perception, "
                                        "recorder, gateways): not live when its deadline passed")
    events: list[str] = []
    done: bool = False


class Observation(Message):
    """What one agent perceives at a tick (perception -> that agent only)."""

    SCHEMA: ClassVar[str] = "pcm.Observation"
    agent: str
    own_pose: Pose
    pose_source: Literal["odometry", "markers", "simulation"] = "simulation"
    sightings: list[SightingMsg]
    hold: bool = False
    peers: list[str] = Field(default_factory=list, description="agents whose valence of the previous tick to await")
    done: bool = False


class MoveMsg(Message):
    """An agent's move for a tick (agent -> world)."""

    SCHEMA: ClassVar[str] = "pcm.Move"
    agent: str
    move: str = Field(min_length=1, max_length=32)


class ValenceMsg(Message):
    """The valence an agent expresses (agent -> everyone); the only thing agents hear of each other."""

    SCHEMA: ClassVar[str] = "pcm.Valence"
    agent: str
    valence: Finite = Field(ge=-1.0, le=1.0)


class Diagnostics(Message):
    """An agent's internal state, for recorders only (agent -> recorder)."""

    SCHEMA: ClassVar[str] = "pcm.Diagnostics"
    agent: str
    fe: Finite
    plan_fe: Finite
    valence: Finite
    e_pos: Finite
    e_neg: Finite
    move: str
    mu: list[Finite]
    sigma: list[Finite]
    prefs: list[list[Finite]]
    believed: dict[str, Pose]
    heard: dict[str, Finite] = Field(default_factory=dict, description="the others' valence this tick used")
    mind_digest: str | None = Field(None, max_length=64,
                                    description="the digest of the parameters the agent's mind was launched with "
                                                "(version 2; None in version 1)")


class MindStep(BaseModel):
    """One imagined step of the best path: the subject's move, the others' predicted moves, the state, its cost."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    move: str = Field(min_length=1, max_length=32, description="the subject's imagined move m^k")
    predicted: dict[str, str] = Field(default_factory=dict,
                                      description="each other agent's predicted move at the step (Pred; else empty)")
    poses: dict[str, Pose] = Field(description="every agent's imagined pose after the step (x m, y m, theta rad)")
    cost: Finite = Field(description="C_s of the imagined state")
    fe: Finite = Field(description="the step's share of the path's FE: a_k C_s = C_s / dp")
    terms: list[list[Finite]] = Field(description="(A, E): a_k omega_{s,b,e} D_KL of perspective b on entity e; "
                                                  "they sum to fe")


class MindRival(BaseModel):
    """The best path under the next best first move, as far as the choice needs it."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    moves: list[str] = Field(description="(dp,) its imagined moves, the first being the next best first move")
    fe: Finite = Field(description="its FE: first_move_fe of its first move")
    terms: list[list[Finite]] = Field(description="(A, E) its cost's terms summed over its steps (sum: fe)")
    blocked: list[bool] = Field(default_factory=list, description="(dp,) True where the subject's imagined move "
                                "was blocked in imagination (not 'stay', and its pose stayed as it was)")


class MindMsg(Message):
    """What an agent imagined and attributes at a tick, for recorders and spectators (agent -> recorders, view).

    Rows of ``prefs``, ``certainty`` and ``terms`` are agents (perspectives), columns
    entities, both in the order of ``entities``.
    """

    SCHEMA: ClassVar[str] = "pcm.Mind"
    agent: str
    entities: list[str] = Field(description="every entity, agents first: the order of rows and columns")
    planned: bool = Field(description="False when the agent was held in place: no plan, path and first moves empty")
    dp: int = Field(ge=1)
    moves: list[str] = Field(description="the move set, in the order of first_move_fe")
    first_move_fe: list[Finite] = Field(description="(M,) FE of the best path under each first move")
    chosen: str = Field(min_length=1, max_length=32, description="the move made")
    fe: Finite = Field(description="FE of the chosen path (the sum of its steps' fe)")
    margin: Finite | None = Field(description="best FE among the other first moves minus fe (None if not planned)")
    own: dict[str, Pose] = Field(description="the subject's world model: every entity's believed pose")
    path: list[MindStep] = Field(description="(dp,) the best path under the chosen first move")
    rival: MindRival | None = Field(None, description="the best path under the next best first move (None if not "
                                                      "planned)")
    attributed: dict[str, dict[str, Pose]] = Field(
        description="for each other agent, the objects' poses in the world the subject attributes to it")
    prefs: list[list[Finite]] = Field(description="(A, E) p_{s,a,e} the plan used")
    certainty: list[list[Finite]] = Field(description="(A, E) c_{s,a,e} of the last update of row a (0: never)")
    certainty_tick: list[int] = Field(description="(A,) the tick of row a's last update (-1: never)")
    mind_digest: str | None = Field(None, max_length=64,
                                    description="the digest of the parameters the agent's mind was launched with "
                                                "(version 2; None in version 1)")


class Status(Message):
    """A service's health: rejected-message counts and state."""

    SCHEMA: ClassVar[str] = "pcm.Status"
    service: str
    state: str
    rejected: dict[str, int] = {}
    detail: str = ""


class RobotCommand(Message):
    """One discrete move for a physical body (world or replay -> that body's gateway).

    ``move_id`` is unique per body within a run; the gateway answers each with a
    ``RobotOutcome`` of the same id.  ``target`` is where the model puts the
    body if nothing is in the way: the gateway drives there on the measured pose.
    """

    SCHEMA: ClassVar[str] = "pcm.RobotCommand"
    body: str
    move_id: int = Field(ge=0)
    forward_m: Finite = Field(ge=-0.5, le=0.5)
    turn_rad: Finite = Field(ge=-3.1416, le=3.1416)
    target: Pose | None = None


class RobotOutcome(Message):
    """How a commanded move ended (gateway -> world)."""

    SCHEMA: ClassVar[str] = "pcm.RobotOutcome"
    body: str
    move_id: int = Field(ge=0)
    status: Literal["done", "failed"]
    reason: str = Field("", max_length=64, description="blocked | timeout | lifted | stopped | estop | no-pose")
    pose: Pose
    seconds: Finite = Field(ge=0.0)


class RobotPose(Message):
    """A physical body's measured pose in the world frame (gateway -> world, recorders)."""

    SCHEMA: ClassVar[str] = "pcm.RobotPose"
    body: str
    pose: Pose
    source: Literal["markers", "odometry", "none"]
    position_sigma_m: float = Field(ge=0.0, description="inf while the robot has not been localised")
    heading_sigma_rad: float = Field(ge=0.0)
    moving: bool = False
    picked_up: bool = False
    markers: list[int] = Field(default_factory=list, description="marker ids in the last frame's fix")


class Heartbeat(Message):
    """'Keep going' from whoever commands the robots; silence for ``stop_after_s`` stops them."""

    SCHEMA: ClassVar[str] = "pcm.Heartbeat"
    stop_after_s: Finite = Field(0.15, gt=0.0, le=5.0)


class Stop(Message):
    """Stop the robots now (run's own stop, or ``pcm estop`` for every run); latched by the gateway."""

    SCHEMA: ClassVar[str] = "pcm.Stop"
    reason: str = Field("", max_length=200)
    release: bool = Field(False, description="lift an earlier emergency stop")


ALL_MESSAGES: tuple[type[Message], ...] = (WorldState, Observation, MoveMsg, ValenceMsg, Diagnostics, MindMsg,
                                           Status, RobotCommand, RobotOutcome, RobotPose, Heartbeat, Stop)

