"""The world as a PettingZoo ``ParallelEnv``: any agent's moves can come from outside.

``parallel_env(scenario, condition=..., seed=...)`` runs the tick loop of
``simulation.run`` (Algorithm 3) with the agents named as in the scenario.
The agents the environment exposes are those not listed in ``pcm_agents``;
the listed ones are played by their PCM minds inside the environment, so a
learned policy can take one agent's place beside PCM agents.

Every agent, exposed or not, keeps its PCM mind: it perceives, infers and
expresses valence as the model says (the valence the others hear), and it is
the appraisal of its own field of consciousness that gives its reward.  Only
its move comes from the caller.

- observation (``gymnasium.spaces.Dict``), what the bus gives the agent:
  ``own_pose`` (x, y, theta in the world frame); for each entity slot ``seen``
  (0/1), ``poses`` (the sighting in the agent's own frame: metres ahead, metres
  to the left, heading relative to the agent's, in (-pi, pi]) and ``track``
  (the track id of a look-alike, -1 otherwise).  A distinguishable entity
  has its own slot; the look-alikes of one class fill their class's slots in
  the order of their track ids, so a slot says nothing of which look-alike it
  is.  ``heard``: the valence each other agent expressed at the previous tick
  (0 at the first, Table 2; the agent's own slot is 0); ``hold``: 1 while the
  scene keeps the agent in place (its action is then ignored: it stays).
- action: an index into the move set (``MoveSet.names``: stay, forward, left,
  right and, if allowed, back).
- reward: minus the free energy C_s of the agent's own field in the state its
  move led to (``Decision.fe`` of the next tick: the FE the agent's own mind
  computes, Appendix 'Free energy'); lower FE, higher reward.
- infos: ``tick``, ``fe``, ``valence`` (expressed now), ``held``, ``blocked``
  (whether its last move was blocked) and the behavioural metrics of the
  agent towards the scenario's targets (``simulation.tick_metrics``).
- truncation after the scenario's iterations; no terminal states.

Pure: no I/O, the same seed gives the same run (``reset(seed=...)`` sets the
run seed: layout and the minds' tie-breaking).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as exc:  # the optional 'env' extra
    raise ImportError(f"pcm_lib.env needs the env extra ({exc.name or 'gymnasium, pettingzoo'} is not installed); "
                      "install it with: bash scripts/bootstrap.sh env  (or: pip install 'pcm[env]')",
                      name=exc.name) from exc

from .beliefs import Sighting
from .mind import Decision, Mind
from .moves import MoveSet
from .scenario import ScenarioDef, build, draw_layout, load_scenario
from .simulation import TickRecord, agent_seeds, make_minds, tick_metrics
from .trajectory import Trajectory, layout_rng
from .visibility import Tracks, sightings
from .world import TickStart, World


def to_own_frame(own: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """A world pose in the frame of an agent at ``own``: (ahead, left, relative heading)."""
    dx, dy = pose[0] - own[0], pose[1] - own[1]
    c, s = math.cos(own[2]), math.sin(own[2])
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(pose[2] - own[2], 2 * math.pi)])


def to_world_frame(own: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """The inverse of ``to_own_frame``."""
    c, s = math.cos(own[2]), math.sin(own[2])
    return np.array([own[0] + c * rel[0] - s * rel[1], own[1] + s * rel[0] + c * rel[1], own[2] + rel[2]])


class PcmParallelEnv(ParallelEnv):
    """A PettingZoo ParallelEnv over one condition of a scenario (see the module's docstring)."""

    metadata = {"name": "pcm_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: str | Path | ScenarioDef, condition: str | None = None, seed: int = 0,
                 pcm_agents: tuple[str, ...] | list[str] = (), planner: str = "fast", params: dict | None = None,
                 render_mode: None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode: this environment does not render (got {render_mode!r})")
        self.scenario = scenario if isinstance(scenario, ScenarioDef) else load_scenario(scenario)
        self.setup = build(self.scenario, condition if condition is not None else next(iter(self.scenario.conditions)),
                           params)
        sc = self.setup.scene
        names = list(sc.names[: sc.n_agents])
        for a in pcm_agents:
            if a not in names:
                raise ValueError(f"pcm_agents: {a!r} is not an agent of {self.setup.scenario} ({', '.join(names)})")
        self.pcm_agents = tuple(a for a in names if a in pcm_agents)
        self.possible_agents = [a for a in names if a not in pcm_agents]
        self.agents: list[str] = []
        self.seed = int(seed)
        self.planner = planner
        self.render_mode = None
        self.moves = MoveSet.from_params(sc.params)
        self._slots = self._slot_table()
        self.tick = 0
        self.records: list[TickRecord] = []

    # --- spaces ------------------------------------------------------------------------
    def _slot_table(self) -> dict:
        """Entity slots: the own slot of each distinguishable entity, the slots of each look-alike class."""
        by_kind: dict[str, list[int]] = {}
        for e, kind in enumerate(self.setup.kinds):
            if kind is not None:
                by_kind.setdefault(kind, []).append(e)
        return by_kind

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Dict:
        sc = self.setup.scene
        e, a = sc.n_entities, sc.n_agents
        return spaces.Dict({
            "own_pose": spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "seen": spaces.MultiBinary(e),
            "poses": spaces.Box(-np.inf, np.inf, (e, 3), np.float64),
            "track": spaces.Box(-1, np.iinfo(np.int64).max, (e,), np.int64),
            "heard": spaces.Box(-1.0, 1.0, (a,), np.float64),
            "hold": spaces.Discrete(2),
        })

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(len(self.moves))

    # --- the loop ----------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.seed = int(seed)
        sc = self.setup.scene
        self.initial = draw_layout(self.scenario, sc, layout_rng(self.seed))
        self.world = World(sc, self.initial, self.setup.events, self.setup.iterations)
        self.minds = make_minds(self.setup, self.initial, self.seed, self.planner)
        self.tracks = [Tracks.new(sc.n_entities) for _ in self.minds]
        self.valence = {i: 0.0 for i in range(sc.n_agents)}  # Table 2: v^0 = 0
        self.blocked = [False] * sc.n_agents
        self.records = []
        self.tick = 0
        self.agents = list(self.possible_agents)
        self._observe(self.world.reset())
        return self._observations(), self._infos()

    def step(self, actions: dict):
        if self.tick >= self.setup.iterations:
            raise RuntimeError("the run is over: call reset()")
        sc = self.setup.scene
        names = sc.names[: sc.n_agents]
        decisions = list(self.decisions)
        for name, act in actions.items():
            if name not in self.agents:
                raise ValueError(f"actions: {name!r} is not an agent of this environment ({', '.join(self.agents)})")
            if not (isinstance(act, (int, np.integer)) and self.action_space(name).contains(int(act))):
                raise ValueError(f"actions.{name}: {act!r} is not a move (0..{len(self.moves) - 1})")
        for i, name in enumerate(names):
            if name in self.possible_agents:
                held = i in self.held
                move = self.moves.index("stay") if held or name not in actions else int(actions[name])
                d = decisions[i]
                decisions[i] = dataclasses.replace(d, move=move, move_name=self.moves.names[move],
                                                   plan_fe=d.fe if held else float("nan"))
        step = self.world.step({a: d.move for a, d in zip(names, decisions)})
        self.blocked = [a in step.blocked for a in names]
        self.valence = {i: d.valence for i, d in enumerate(decisions)}
        self.records.append(TickRecord(self.tick, self.poses, decisions, list(self.blocked), self.fired,
                                       frozenset(self.held)))
        over = step.next.over
        self._observe(step.next)
        obs, infos = self._observations(), self._infos()
        rewards = {a: -float(self.decisions[names.index(a)].fe) for a in self.agents}
        terminations = {a: False for a in self.agents}
        truncations = {a: over for a in self.agents}
        if over:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _observe(self, now: TickStart) -> None:
        """The state at the start of tick ``now`` (after its events): sightings, every mind's step.

        The PCM agents plan their move; the exposed agents' minds perceive, infer
        and express only (their move comes with the next ``step``).  After the
        last tick no event fires and nobody plans: the minds only appraise the
        final state (the last rewards).
        """
        sc, t = self.setup.scene, now.tick
        self.tick = t
        self.fired = list(now.events)
        self.held = set(now.held)
        self.poses = now.poses
        playing = not now.over
        names = sc.names[: sc.n_agents]
        self.sights: list[list[Sighting]] = []
        self.decisions: list[Decision] = []
        for i, mind in enumerate(self.minds):
            sights = sightings(sc, self.poses, i, self.tracks[i], self.setup.kinds)
            heard = {j: v for j, v in self.valence.items() if j != i}
            plans = playing and names[i] in self.pcm_agents
            self.decisions.append(mind.step(t, self.poses[i], sights, heard, hold=(i in self.held) or not plans))
            self.sights.append(sights)

    def _observation(self, i: int) -> dict:
        sc = self.setup.scene
        own = self.poses[i]
        seen = np.zeros(sc.n_entities, dtype=np.int8)
        poses = np.zeros((sc.n_entities, 3))
        track = np.full(sc.n_entities, -1, dtype=np.int64)
        queues = {k: list(v) for k, v in self._slots.items()}
        for s in sorted(self.sights[i], key=lambda s: (s.entity is None, s.track if s.track is not None else -1)):
            slot = s.entity if s.entity is not None else queues[s.kind].pop(0)
            seen[slot] = 1
            poses[slot] = to_own_frame(own, s.pose)
            if s.entity is None:
                track[slot] = s.track
        heard = np.array([0.0 if j == i else self.valence[j] for j in range(sc.n_agents)])
        return {"own_pose": np.array(own, dtype=np.float64), "seen": seen, "poses": poses, "track": track,
                "heard": heard, "hold": int(i in self.held)}

    def _observations(self) -> dict:
        names = list(self.setup.scene.names)
        return {a: self._observation(names.index(a)) for a in self.possible_agents if a in self.agents}

    def _infos(self) -> dict:
        names = list(self.setup.scene.names)
        out = {}
        for a in self.agents:
            i = names.index(a)
            rec = TickRecord(self.tick, self.poses, self.decisions, self.blocked)
            out[a] = {"tick": self.tick, "held": i in self.held, "blocked": bool(self.blocked[i]),
                      **tick_metrics(self.setup, rec, subject=i)}  # fe, valence, aa_move_*, aa_look_*, ja_*
        return out

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass

    def trajectory(self) -> Trajectory:
        """The ticks played so far, as the notebook API's Trajectory."""
        return Trajectory.of_records(self.setup, self.seed, self.initial.copy(), self.records)


def parallel_env(scenario: str | Path | ScenarioDef, condition: str | None = None, seed: int = 0,
                 pcm_agents: tuple[str, ...] | list[str] = (), planner: str = "fast", params: dict | None = None,
                 render_mode: None = None) -> PcmParallelEnv:
    """The PettingZoo ParallelEnv of ``scenario`` in ``condition``; ``pcm_agents`` stay PCM minds."""
    return PcmParallelEnv(scenario, condition, seed, pcm_agents, planner, params, render_mode)


class MindPolicy:
    """A PCM mind as a policy of an exposed agent, acting from its observations alone.

    Built after ``reset`` (the mind's prior is the run's initial layout, known to
    every participant).  With every exposed agent played by a ``MindPolicy`` the
    environment runs exactly ``simulation.run``.
    """

    def __init__(self, env: PcmParallelEnv, agent: str, planner: str | None = None):
        setup = env.setup
        self.index = list(setup.scene.names).index(agent)
        self.kinds = setup.kinds
        seed = agent_seeds(env.seed, setup.scene.n_agents)[self.index]
        self.mind = Mind(setup.scene, self.index, setup.specs[self.index], env.initial, setup.kinds, seed,
                         planner or env.planner)
        self.tick = 0

    def sightings(self, obs: dict) -> list[Sighting]:
        """The observation's sightings back in the world frame."""
        own = np.asarray(obs["own_pose"], dtype=float)
        out = []
        for slot in np.flatnonzero(obs["seen"]):
            pose = to_world_frame(own, obs["poses"][slot])
            if self.kinds[slot] is None:
                out.append(Sighting(pose, int(slot)))
            else:
                out.append(Sighting(pose, None, self.kinds[slot], int(obs["track"][slot])))
        return out

    def __call__(self, obs: dict) -> int:
        heard = {j: float(v) for j, v in enumerate(obs["heard"]) if j != self.index}
        d = self.mind.step(self.tick, obs["own_pose"], self.sightings(obs), heard, hold=bool(obs["hold"]))
        self.tick += 1
        return d.move
