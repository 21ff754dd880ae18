"""How a run is deployed: which agents a person plays, which bodies are physical robots.

Not the model: ``pcm_lib.scenario`` knows nothing of people or robots and refuses
their keys like any unknown field.  A scenario file still says them where users
write them: ``kind = "human"`` (or ``"pcm"``) on an agent, also in a condition's
override of an agent, and ``robot = "NAME"`` on an agent entity.
``load_deployed`` reads the file once, takes those keys out (checked, an error
naming the field), and hands the rest to pcm_lib's validation.  The run's spec
adds ``--human`` (``Deployment.with_humans``) and its robots file
(``node.physical_robots``).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from pcm_lib.scenario import ScenarioDef, ScenarioError, parse_scenario, read_scenario

_ROBOT = TypeAdapter(Annotated[str, Field(min_length=1)])
_KIND = TypeAdapter(Literal["pcm", "human"])


class Deployment(BaseModel):
    """Who plays which agent and which body is a robot, in one run."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    humans: tuple[str, ...] = Field((), description="the agents a person plays")
    robots: dict[str, str] = Field(default_factory=dict,
                                   description="body -> the robot of the run's robots file that embodies it")

    def with_humans(self, humans: tuple[str, ...], agents: tuple[str, ...], scenario: str) -> "Deployment":
        """This deployment with the agents of ``--human`` played by people too; a name that is not
        one of ``agents`` is a ScenarioError naming it."""
        for h in humans:
            if h not in agents:
                raise ScenarioError(f"--human {h!r}: not an agent of {scenario} ({', '.join(agents)})")
        if not humans:
            return self
        return self.model_copy(update={"humans": tuple(sorted(set(self.humans) | set(humans)))})


def _take(table: object, key: str, adapter: TypeAdapter, where: str, source: str) -> object:
    """``table[key]`` checked by ``adapter``, and removed from ``table`` (None if absent or not a table)."""
    if not isinstance(table, dict) or key not in table:
        return None
    try:
        return adapter.validate_python(table.pop(key))
    except ValidationError as exc:
        raise ScenarioError(f"{source}: invalid scenario: {where}: {exc.errors()[0]['msg']}") from None


def _list(data: dict, key: str) -> list:
    value = data.get(key)
    return value if isinstance(value, list) else []


def split_deployment(data: dict, source: str = "<scenario>",
                     condition: str | None = None) -> tuple[dict, Deployment]:
    """The scenario's tables without their deployment keys, and the deployment those said in
    ``condition`` (default: the first; a condition may override an agent's ``kind``).

    Malformed tables around the keys are left for ``parse_scenario`` to name.
    """
    data = copy.deepcopy(data)
    robots = {}
    for i, e in enumerate(_list(data, "entities")):
        robot = _take(e, "robot", _ROBOT, f"entities.{i}.robot", source)
        if robot is not None:
            if e.get("kind") not in (None, "agent"):  # a missing kind is parse_scenario's to name
                raise ScenarioError(f"{source}: invalid scenario: entities.{i}.robot: "
                                    "only agents can be physical robots")
            if isinstance(e.get("name"), str):  # a missing or bad name is parse_scenario's to name
                robots[e["name"]] = robot
    kinds = {}
    for i, a in enumerate(_list(data, "agents")):
        kind = _take(a, "kind", _KIND, f"agents.{i}.kind", source)
        if isinstance(a, dict) and isinstance(a.get("name"), str):
            kinds[a["name"]] = kind
    conditions = data.get("conditions")
    conditions = conditions if isinstance(conditions, dict) else {}
    chosen = condition if condition is not None else next(iter(conditions), None)
    for cname, cond in conditions.items():
        overrides = cond.get("agents") if isinstance(cond, dict) else None
        for aname, over in (overrides.items() if isinstance(overrides, dict) else ()):
            kind = _take(over, "kind", _KIND, f"conditions.{cname}.agents.{aname}.kind", source)
            if cname == chosen and kind is not None:
                kinds[aname] = kind
    humans = tuple(a for a, kind in kinds.items() if kind == "human")
    return data, Deployment(humans=humans, robots=robots)


def load_deployed(ref: str | Path, condition: str | None = None) -> tuple[ScenarioDef, Deployment]:
    """A built-in name or a scenario file: the model (pcm_lib's validation) and the deployment it
    says in ``condition`` (``split_deployment``); errors name the field and the problem."""
    data, source = read_scenario(ref)
    model, deployment = split_deployment(data, source, condition)
    return parse_scenario(model, source), deployment


def check_transport(deployment: Deployment, robots_file: object, transport: str) -> list[str]:
    """A deployment on ``transport``: robots (the scenario's or a robots file's) need the zenoh
    transport, which alone runs their gateways (a ValueError otherwise); the notices to print
    when people the scenario names are played by their PCM minds instead (no page off zenoh)."""
    if transport != "zenoh" and (deployment.robots or robots_file is not None):
        bodies = ", ".join(f"{b} (robot = {r!r})" for b, r in deployment.robots.items()) or "the robots file's bodies"
        raise ValueError(f"{bodies}: robots need their gateway processes: run physical bodies with "
                         f"--transport zenoh, not {transport}")
    if transport == "zenoh":
        return []
    return [f"# {h} (kind = \"human\") is played by its PCM mind: a person plays only over --transport zenoh"
            for h in deployment.humans]


def load_simulated(ref: str | Path) -> ScenarioDef:
    """The model of a scenario that every trial simulates whole, for experiments and sweeps.

    A trial runs every agent as its PCM mind and every body in simulation, so a
    file that deploys people or robots is refused, naming them, rather than run
    as something it does not say.
    """
    model, deployment = load_deployed(ref)
    if deployment.humans or deployment.robots:
        said = [f"{h} played by a person" for h in deployment.humans]
        said += [f"{b} embodied by robot {r!r}" for b, r in deployment.robots.items()]
        raise ScenarioError(f"{ref}: {', '.join(said)}: only `pcm run` deploys people and robots; an experiment "
                            "simulates every agent by its PCM mind (use a copy of the file without kind/robot)")
    return model
