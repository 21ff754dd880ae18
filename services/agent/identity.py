"""Which mind an agent's records come from: the digest of the parameters it was launched with.

An agent's diagnostics and mind record carry ``mind_digest``; the launcher
computes the digest each agent of the run should have from the run's own
setup, so a record from a mind launched otherwise (a stale process of another
run under the same run id, an agent restarted with other parameters) is told
apart from the mind the run names, although its name and run id are the same.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from pcm_lib.scenario import Setup
from pcm_lib.simulation import agent_seeds


def mind_digest(setup: Setup, agent: str, initial: np.ndarray, seed: int, planner: str) -> str:
    """16 hex digits of SHA-256 over everything a mind is built from (``pcm_lib.mind.Mind``): the agent's
    name and index, its spec (p, I^p, I^m, dp, Pred, Scb), the run's ModelParams, the entities and their
    kinds, the initial poses (its prior), its tie-breaking seed and the planner.  Two processes give the
    same digest exactly when they build the same mind; floats enter by their shortest exact repr."""
    sc = setup.scene
    i = list(sc.names).index(agent)
    spec = setup.specs[i]
    doc = {"agent": agent, "index": i, "prefs": spec.prefs.tolist(), "ip": spec.ip.tolist(), "im": spec.im.tolist(),
           "dp": spec.dp, "pred": spec.pred, "scb": spec.scb, "params": sc.params.model_dump(mode="json"),
           "entities": list(sc.names), "kinds": list(setup.kinds),
           "initial": np.asarray(initial, dtype=float).tolist(),
           "seed": agent_seeds(seed, sc.n_agents)[i], "planner": planner}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def run_minds(setup: Setup, initial: np.ndarray, seed: int, planner: str, humans: tuple[str, ...] = ()) -> dict:
    """Each mind-played agent of the run -> its ``mind_digest`` (a person's agent has no mind)."""
    return {a: mind_digest(setup, a, initial, seed, planner)
            for a in setup.scene.names[: setup.scene.n_agents] if a not in humans}
