"""Situations as data: a validated scenario file, its conditions, its initial layout.

A scenario (TOML) names the entities and their bodies, each agent's parameters
as the paper's tables give them (preference rows, influence rows up to a
factor, dp, Pred, Scb), the scripted events, any override of the model's open
choices, the random layout of initial poses, and the conditions, each a set of
overrides.  Nothing else distinguishes one situation from another.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError, field_validator, model_validator

from .bodies import Body, cozmo_body, cube_body
from .mind import AgentSpec
from .params import ModelParams
from .perspective import Scene
from .world import SceneEvent


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names the field and the problem."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


Range = tuple[FiniteFloat, FiniteFloat]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Distance = tuple[NonNegative, NonNegative]


def _finite_params(params: dict) -> dict:
    """ModelParams overrides must be finite numbers (ModelParams' own bounds come after)."""
    for key, value in params.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{key}: {value} is not a finite number")
    return params


class EntityDef(_Strict):
    name: str = Field(min_length=1)
    kind: Literal["agent", "object"]
    body: Literal["cozmo", "cube"] | None = None
    mesh: str | None = Field(None, description="path to a closed mesh file, instead of a built-in body")
    lookalike: str | None = Field(None, description="entities of one look-alike class can be confused")

    @model_validator(mode="after")
    def _one_body(self) -> "EntityDef":
        if (self.body is None) == (self.mesh is None):
            raise ValueError("give exactly one of 'body' or 'mesh'")
        return self


class AgentDef(_Strict):
    name: str
    prefs: list[list[float]] = Field(description="p_{s,a,e}: one row per agent, one column per entity")
    ip: list[list[float]] | None = Field(None, description="I^p_{s,a,.} rows up to a factor; default: self only")
    im: list[list[float]] | None = Field(None, description="I^m_{s,a,.} rows up to a factor; default: self only")
    dp: int = Field(1, ge=1, le=6)
    pred: bool = False
    scb: bool = False


class PlacementDef(_Strict):
    """Where an entity starts: absolute ranges, or relative to an entity placed before."""

    entity: str
    relative_to: str | None = None
    x_m: Range | None = None
    y_m: Range | None = None
    distance_m: Distance | None = None
    bearing_deg: Range | None = Field(None, description="from the reference's heading, counter-clockwise")
    facing: str | None = Field(None, description="turn to face this entity, then add heading_deg")
    heading_deg: Range = (0.0, 0.0)

    @model_validator(mode="after")
    def _consistent(self) -> "PlacementDef":
        if self.relative_to is None:
            if self.x_m is None or self.y_m is None:
                raise ValueError("an absolute placement needs x_m and y_m")
        elif self.distance_m is None or self.bearing_deg is None:
            raise ValueError("a relative placement needs distance_m and bearing_deg")
        for name in ("x_m", "y_m", "distance_m", "bearing_deg", "heading_deg"):
            r = getattr(self, name)
            if r is not None and r[0] > r[1]:
                raise ValueError(f"{name}: range [{r[0]}, {r[1]}] is reversed")
        return self


class EventDef(_Strict):
    at: int = Field(ge=0)
    action: Literal["swap", "reset", "turn", "hold"]
    entities: list[str] = Field(min_length=1)
    angle_deg: FiniteFloat = 0.0
    duration: int = Field(0, ge=0, description="ticks a 'hold' lasts")


class ConditionDef(_Strict):
    agents: dict[str, dict] = Field(default_factory=dict, description="per-agent overrides of AgentDef fields")
    events: list[EventDef] = Field(default_factory=list, description="events added in this condition")
    params: dict = Field(default_factory=dict)

    @field_validator("params")
    @classmethod
    def _finite(cls, v: dict) -> dict:
        return _finite_params(v)


class EffectDef(_Strict):
    """An end-state effect the paper reports: t of the linear trend over ``order``."""

    metric: Literal["fe", "valence", "aa_move", "aa_look", "ja"]
    target: str | None = None
    t: FiniteFloat
    df: int = Field(gt=0)
    p: float = Field(ge=0, le=1)


class PredictionDef(_Strict):
    """An end-state effect the model itself predicts where the paper reports none: the sign of the trend's t.

    Not from the paper: what the equations imply for a situation the paper did not run
    (the scenario file says why), checked like a paper effect (sign, p < 0.05).
    """

    metric: Literal["fe", "valence", "aa_move", "aa_look", "ja"]
    target: str | None = None
    sign: Literal[-1, 1]
    why: str = ""


class ScenarioDef(_Strict):
    name: str
    description: str = ""
    iterations: int = Field(70, ge=1)
    hold_iterations: int = Field(3, ge=0, description="the agents stay in place for the first ticks")
    params: dict = Field(default_factory=dict, description="overrides of ModelParams")
    entities: list[EntityDef] = Field(min_length=2)
    agents: list[AgentDef] = Field(min_length=1)
    layout: list[PlacementDef]
    min_clearance_m: NonNegative = 0.01
    events: list[EventDef] = Field(default_factory=list)
    conditions: dict[str, ConditionDef] = Field(default_factory=lambda: {"default": ConditionDef()})
    targets: list[str] = Field(default_factory=list, description="entities the metrics are reported for")
    order: list[str] | None = Field(None, description="conditions in the order of the paper's trend tests")
    paths: list[str] | None = Field(None, description="the two conditions whose paths the paper shows (panel b)")
    paper_effects: list[EffectDef] = Field(default_factory=list)
    model_predictions: list[PredictionDef] = Field(default_factory=list,
                                                   description="effects the model predicts (not from the paper)")

    @field_validator("params")
    @classmethod
    def _finite(cls, v: dict) -> dict:
        return _finite_params(v)

    @model_validator(mode="after")
    def _cross_check(self) -> "ScenarioDef":
        names = [e.name for e in self.entities]
        if len(set(names)) != len(names):
            raise ValueError(f"entities: duplicate names in {names}")
        agents = [e.name for e in self.entities if e.kind == "agent"]
        if names[: len(agents)] != agents:
            raise ValueError("entities: list the agents first, then the objects")
        if sorted(a.name for a in self.agents) != sorted(agents):
            raise ValueError(f"agents: need exactly one entry per agent entity {agents}")
        n_a, n_e = len(agents), len(names)
        for a in self.agents:
            _check_matrix(f"agents.{a.name}.prefs", a.prefs, n_a, n_e, lo=0.0, hi=1.0)
            for key in ("ip", "im"):
                m = getattr(a, key)
                if m is not None:
                    _check_matrix(f"agents.{a.name}.{key}", m, n_a, n_a, lo=0.0, hi=None, row_positive=True)
        placed: list[str] = []
        for i, pl in enumerate(self.layout):
            for ref_field in ("entity", "relative_to", "facing"):
                ref = getattr(pl, ref_field)
                if ref is not None and ref not in names:
                    raise ValueError(f"layout[{i}].{ref_field}: unknown entity {ref!r}")
            if pl.relative_to is not None and pl.relative_to not in placed:
                raise ValueError(f"layout[{i}].relative_to: {pl.relative_to!r} must be placed before {pl.entity!r}")
            if pl.facing is not None and pl.facing not in placed:
                raise ValueError(f"layout[{i}].facing: {pl.facing!r} must be placed before {pl.entity!r}")
            placed.append(pl.entity)
        if sorted(placed) != sorted(names):
            raise ValueError(f"layout: place every entity exactly once (placed {placed})")
        for t in self.targets:
            if t not in names:
                raise ValueError(f"targets: unknown entity {t!r}")
        if self.paths is not None and (len(self.paths) != 2 or not set(self.paths) <= set(self.conditions)):
            raise ValueError(f"paths: two of the conditions {sorted(self.conditions)}")
        if self.order is not None and sorted(self.order) != sorted(self.conditions):
            raise ValueError(f"order: must list every condition once ({sorted(self.conditions)})")
        for where, effs in (("paper_effects", self.paper_effects), ("model_predictions", self.model_predictions)):
            for i, eff in enumerate(effs):
                if eff.metric in ("aa_move", "aa_look", "ja") and eff.target not in self.targets:
                    raise ValueError(f"{where}[{i}].target: {eff.target!r} is not one of targets {self.targets}")
        for cname, cond in self.conditions.items():
            for aname, over in cond.agents.items():
                if aname not in agents:
                    raise ValueError(f"conditions.{cname}.agents: unknown agent {aname!r}")
                bad = set(over) - set(AgentDef.model_fields) - {"name"}
                if bad:
                    raise ValueError(f"conditions.{cname}.agents.{aname}: unknown fields {sorted(bad)}")
                for key, cols in (("prefs", n_e), ("ip", n_a), ("im", n_a)):
                    m = over.get(key)
                    if isinstance(m, list) and all(isinstance(r, list) and all(
                            isinstance(v, (int, float)) for v in r) for r in m):  # wrong types: build() names them
                        _check_matrix(f"conditions.{cname}.agents.{aname}.{key}", over[key], n_a, cols, lo=0.0,
                                      hi=1.0 if key == "prefs" else None, row_positive=key != "prefs")
        for ev_list, where in [(self.events, "events")] + [
            (c.events, f"conditions.{n}.events") for n, c in self.conditions.items()
        ]:
            for i, ev in enumerate(ev_list):
                for ent in ev.entities:
                    if ent not in names:
                        raise ValueError(f"{where}[{i}].entities: unknown entity {ent!r}")
                if ev.action == "swap" and len(ev.entities) != 2:
                    raise ValueError(f"{where}[{i}]: a swap needs exactly two entities")
        return self


def condition_order(sc: "ScenarioDef") -> list[str]:
    return list(sc.order) if sc.order else list(sc.conditions)


def _check_matrix(where: str, m: list[list[float]], rows: int, cols: int, lo: float, hi: float | None,
                  row_positive: bool = False) -> None:
    if len(m) != rows or any(len(r) != cols for r in m):
        raise ValueError(f"{where}: expected {rows} rows of {cols} values")
    for i, r in enumerate(m):
        for j, v in enumerate(r):
            if not math.isfinite(v) or v < lo or (hi is not None and v > hi):
                rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
                raise ValueError(f"{where}[{i}][{j}]: {v} is outside {rng}")
        if row_positive and sum(r) <= 0:
            raise ValueError(f"{where}[{i}]: a row needs a positive weight")


# --- loading ------------------------------------------------------------------------

PAPER_SITUATIONS = ("situation1", "situation2", "situation3", "situation4")
BUILTIN = PAPER_SITUATIONS + ("crowd",)  # crowd: situation 2 with five others (not from the paper)


def builtin_path(name: str) -> Path:
    return Path(str(resources.files("pcm_lib") / "scenarios" / f"{name}.toml"))


def _format_error(source: str, err: ValidationError) -> str:
    """One line: the source, then each field and its problem."""
    problems = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        problems.append(f"{loc}: {msg}" if loc else msg)
    return f"{source}: invalid scenario: " + "; ".join(problems)


def read_scenario(ref: str | Path) -> tuple[dict, str]:
    """The tables of a built-in scenario (``situation1``..) or a TOML file, and where they come from,
    not yet validated (``parse_scenario``)."""
    path = builtin_path(str(ref)) if str(ref) in BUILTIN else Path(ref)
    if not path.exists():
        raise ScenarioError(f"{ref}: no such scenario (built-ins: {', '.join(BUILTIN)}) or file")
    try:
        return tomllib.loads(path.read_text()), str(path)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None


def load_scenario(ref: str | Path) -> ScenarioDef:
    """A built-in name (``situation1``..) or a TOML path; errors name field and problem.

    The model alone: a key this schema does not have is refused like any unknown field.
    """
    return parse_scenario(*read_scenario(ref))


def parse_scenario(data: dict, source: str = "<scenario>") -> ScenarioDef:
    try:
        sc = ScenarioDef.model_validate(data)
        ModelParams(**sc.params)
        for n, c in sc.conditions.items():
            ModelParams(**{**sc.params, **c.params})
    except ValidationError as exc:
        raise ScenarioError(_format_error(source, exc)) from None
    return sc


# --- building a run -----------------------------------------------------------------


class Setup(BaseModel):
    """Everything a run of one condition needs, resolved."""

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)

    scenario: str
    condition: str
    scene: Scene
    specs: tuple[AgentSpec, ...]
    kinds: tuple[str | None, ...]
    events: tuple[SceneEvent, ...]
    iterations: int
    hold_iterations: int
    targets: tuple[int, ...]


def _body(e: EntityDef, cache: dict) -> Body:
    key = e.mesh or e.body
    if key not in cache:
        if e.mesh is not None:
            cache[key] = Body.load(e.name, e.mesh)
        else:
            cache[key] = cozmo_body() if e.body == "cozmo" else cube_body()
    return cache[key]


def build(sc: ScenarioDef, condition: str, overrides: dict | None = None) -> Setup:
    """Resolve one condition into a scene, agent specs and events.

    ``overrides`` replace ModelParams fields for this run (sensitivity analyses).
    """
    if condition not in sc.conditions:
        raise ScenarioError(f"{sc.name}: unknown condition {condition!r}; conditions: {', '.join(sc.conditions)}")
    cond = sc.conditions[condition]
    try:
        params = ModelParams(**{**sc.params, **cond.params, **(overrides or {})})
    except ValidationError as exc:
        raise ScenarioError(_format_error(f"{sc.name}: params", exc)) from None
    names = tuple(e.name for e in sc.entities)
    agents = [e.name for e in sc.entities if e.kind == "agent"]
    cache: dict = {}
    scene = Scene(names, tuple(_body(e, cache) for e in sc.entities), len(agents), params)
    specs = []
    by_name = {a.name: a for a in sc.agents}
    n_a = len(agents)
    eye = np.eye(n_a).tolist()
    for name in agents:
        try:
            a = AgentDef.model_validate({**by_name[name].model_dump(), **cond.agents.get(name, {})})
        except ValidationError as exc:
            raise ScenarioError(_format_error(f"{sc.name}: conditions.{condition}.agents.{name}", exc)) from None
        specs.append(AgentSpec(name, np.array(a.prefs), np.array(a.ip or eye), np.array(a.im or eye),
                               a.dp, a.pred, a.scb))
    events = tuple(
        SceneEvent(ev.at, ev.action, tuple(names.index(x) for x in ev.entities), math.radians(ev.angle_deg),
                   ev.duration)
        for ev in [*sc.events, *cond.events]
    )
    if sc.hold_iterations:
        events += (SceneEvent(0, "hold", tuple(range(n_a)), 0.0, sc.hold_iterations),)
    return Setup(
        scenario=sc.name, condition=condition, scene=scene, specs=tuple(specs),
        kinds=tuple(e.lookalike for e in sc.entities), events=events, iterations=sc.iterations,
        hold_iterations=sc.hold_iterations, targets=tuple(names.index(t) for t in sc.targets),
    )


def draw_layout(sc: ScenarioDef, scene: Scene, rng: np.random.Generator, max_tries: int = 10_000) -> np.ndarray:
    """Initial poses (E, 3) drawn under the layout's constraints, bodies apart by the clearance."""
    names = [e.name for e in sc.entities]
    for _ in range(max_tries):
        poses = np.zeros((len(names), 3))
        for pl in sc.layout:
            i = names.index(pl.entity)
            if pl.relative_to is None:
                x, y = rng.uniform(*pl.x_m), rng.uniform(*pl.y_m)
            else:
                ref = poses[names.index(pl.relative_to)]
                d = rng.uniform(*pl.distance_m)
                b = ref[2] + math.radians(rng.uniform(*pl.bearing_deg))
                x, y = ref[0] + d * math.cos(b), ref[1] + d * math.sin(b)
            h = math.radians(rng.uniform(*pl.heading_deg))
            if pl.facing is not None:
                t = poses[names.index(pl.facing)]
                h += math.atan2(t[1] - y, t[0] - x)
            poses[i] = (x, y, h)
        d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
        need = scene.radii[:, None] + scene.radii[None, :] + sc.min_clearance_m
        np.fill_diagonal(d, np.inf)
        if (d >= need).all():
            return poses
    raise ScenarioError(f"{sc.name}: layout: no placement satisfies the clearances in {max_tries} draws")
