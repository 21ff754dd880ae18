"""A run as data: ``run(scenario, condition, seed)`` -> ``Trajectory``, and its table.

The notebook entry point.  ``run`` resolves the scenario exactly as every
transport of ``pcm run`` does (the same layout stream, the same agents'
seeds) and runs the in-process loop of ``simulation.run``; the trajectory it
returns holds each tick's ground-truth poses and each agent's decision.
``Trajectory.to_pandas`` gives one row per iteration and agent, with the
paper's behavioural metrics of that agent towards the scenario's targets
(``simulation.tick_metrics``).  pandas is imported only when a table is asked
for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .scenario import ScenarioDef, Setup, build, draw_layout, load_scenario
from .simulation import TickRecord, tick_metrics
from .simulation import run as run_loop

#: the layout stream's tag: a run's initial layout is drawn from SeedSequence([seed, LAYOUT_STREAM])
LAYOUT_STREAM = 0x1A70


def layout_rng(seed: int) -> np.random.Generator:
    """The initial layout's own stream, independent of the agents' tie-breaking."""
    return np.random.default_rng(np.random.SeedSequence([seed, LAYOUT_STREAM]))


def pandas():
    """The pandas module, or an ImportError saying how to get it."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError("tables need pandas: pip install 'pcm[notebook]' (or pandas)") from None
    return pd


@dataclass(frozen=True)
class Trajectory:
    """Every tick of one run: where everything stood and what each agent did."""

    setup: Setup
    seed: int
    initial: np.ndarray  # (E, 3) the drawn layout
    records: tuple[TickRecord, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return self.setup.scene.names

    @property
    def agents(self) -> tuple[str, ...]:
        return self.setup.scene.names[: self.setup.scene.n_agents]

    def __len__(self) -> int:
        return len(self.records)

    @property
    def poses(self) -> np.ndarray:
        """(T, E, 3): each entity's pose at the start of each tick (after scripted events)."""
        return np.stack([r.poses for r in self.records]) if self.records else np.zeros((0, len(self.names), 3))

    def _per_agent(self, key: str) -> np.ndarray:
        return np.array([[getattr(d, key) for d in r.decisions] for r in self.records], dtype=float).reshape(
            len(self.records), len(self.agents))

    @property
    def fe(self) -> np.ndarray:
        """(T, A): each agent's free energy C_s of its current state at each tick."""
        return self._per_agent("fe")

    @property
    def valence(self) -> np.ndarray:
        """(T, A): the valence each agent expressed at each tick."""
        return self._per_agent("valence")

    @property
    def moves(self) -> list[list[str]]:
        """Each tick's move name per agent."""
        return [[d.move_name for d in r.decisions] for r in self.records]

    def rows(self) -> list[dict]:
        """One dict per tick and agent: ids, FE, valence, move, pose, blocked and the metrics."""
        s = self.setup
        out = []
        for r in self.records:
            for i, name in enumerate(self.agents):
                d = r.decisions[i]
                x, y, th = (float(v) for v in r.poses[i])
                row = {"situation": s.scenario, "condition": s.condition, "seed": self.seed,
                       "iteration": r.tick + 1, "tick": r.tick, "agent": name, "move": d.move_name,
                       "blocked": bool(r.blocked[i]), "x": x, "y": y, "theta": th, "plan_fe": d.plan_fe,
                       "e_pos": d.e_pos, "e_neg": d.e_neg}
                row.update(tick_metrics(s, r, subject=i))  # fe, valence, aa_move_*, aa_look_*, ja_*
                out.append(row)
        return out

    def to_pandas(self):
        """A DataFrame of ``rows()``: one row per iteration (1-based, as in the paper) and agent."""
        return pandas().DataFrame(self.rows())


def run(scenario: str | Path | ScenarioDef, condition: str | None = None, seed: int = 0, planner: str = "fast",
        params: dict | None = None) -> Trajectory:
    """One run of ``scenario`` (a built-in name, a TOML path or a parsed scenario) in ``condition``.

    ``condition`` defaults to the scenario's first; ``params`` override ModelParams
    fields.  The same scenario, condition and seed give the trajectory of
    ``pcm run`` with any transport.
    """
    sc = scenario if isinstance(scenario, ScenarioDef) else load_scenario(scenario)
    setup = build(sc, condition if condition is not None else next(iter(sc.conditions)), params)
    initial = draw_layout(sc, setup.scene, layout_rng(seed))
    return Trajectory(setup, seed, initial.copy(), tuple(run_loop(setup, initial, seed, planner)))
