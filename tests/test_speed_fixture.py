"""The experiment's metrics, to the last digit, against trials recorded before its speed-ups.

``fixtures/speed/trials.json`` holds the metric rows of two trials of every
condition of the four situations, made by ``fixtures/speed/make_fixture.py``
with every ModelParams field pinned and with copies of the scenario files, so
the comparison stays valid whatever the defaults or the built-in scenarios
become.  On the platform that recorded them (numpy's version and the SIMD
targets it dispatches to, ``spec.platform``) equality is exact: a faster path
must compute the same floats.  On another CPU numpy's kernels round the last
bits differently (AVX2 against AVX-512: 2.3e-13 at most over these runs), so
there every move, flag and count must still be equal and a float may differ
by ``CROSS_PLATFORM_RTOL`` of itself.
"""

import json
import math
from pathlib import Path

import pytest

from services.science.experiment import run_trial

HERE = Path(__file__).parent / "fixtures" / "speed"
FIXTURE = json.loads((HERE / "trials.json").read_text())
SPEC = FIXTURE["spec"]
PARAMS = tuple(SPEC["params"].items())
CROSS_PLATFORM_RTOL = 1e-9


def _platform() -> dict:
    """The fixture maker's own ``platform``, so that the two never disagree on what a platform is."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_fixture", HERE / "make_fixture.py")
    maker = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(maker)
    return maker.platform()


EXACT = SPEC.get("platform") == _platform()


def _equal(value, got) -> bool:
    if EXACT or not isinstance(value, float):
        return got == value
    return isinstance(got, float) and math.isclose(got, value, rel_tol=CROSS_PLATFORM_RTOL, abs_tol=1e-15)


def _same(run: dict, rows: list[list]) -> None:
    names = run["columns"]
    assert len(rows) == len(run["rows"])
    for want, got in zip(run["rows"], rows):
        got = dict(zip(names, got))  # extra columns a newer experiment adds are not compared
        for name, value in zip(names, want):
            if isinstance(value, float) and value != value:  # NaN (no decision recorded)
                assert got[name] != got[name], (run["situation"], run["condition"], run["trial"], name)
            else:
                assert _equal(value, got[name]), (run["situation"], run["condition"], run["trial"], want[3], name,
                                                  value, got[name], "exact" if EXACT else "across platforms")


def _targets(run: dict) -> list[str]:
    return [c[len("aa_move_"):] for c in run["columns"] if c.startswith("aa_move_")]


@pytest.mark.parametrize("run", FIXTURE["runs"], ids=lambda r: f"{r['situation']}-{r['condition']}-{r['trial']}")
def test_experiment_trial_matches_the_recorded_metrics(run):
    rows = run_trial(str(HERE / run["scenario"]), run["situation"], run["condition"], SPEC["seed"], run["trial"],
                     "direct", _targets(run), PARAMS)
    _same(run, rows)


@pytest.mark.parametrize("key", [("situation3", "def", 0), ("situation4", "fb", 1)])
def test_services_on_the_inproc_bus_match_the_recorded_metrics(key):
    run = next(r for r in FIXTURE["runs"] if (r["situation"], r["condition"], r["trial"]) == key)
    rows = run_trial(str(HERE / run["scenario"]), run["situation"], run["condition"], SPEC["seed"], run["trial"],
                     "inproc", _targets(run), PARAMS)
    _same(run, rows)



@pytest.mark.parametrize("situation, condition", [("situation3", "sad"), ("situation4", "fb")])
def test_a_minds_reused_fields_and_plans_equal_the_plain_functions(situation, condition):
    """Every tick: C_s and the own field as subject_cost and view_fields give them, the plan as plan_fast's.

    Situation 4's agent1 weighs agent2's perspective in C_s (I^m), so its own
    field is not C_s's batch of fields; situation 3's agents weigh only their own.
    """
    import numpy as np

    from pcm_lib.perspective import field_values, view_fields
    from pcm_lib.planning import plan_fast, subject_cost
    from pcm_lib.scenario import build, draw_layout, load_scenario
    from pcm_lib.simulation import make_minds
    from pcm_lib.visibility import Tracks, sightings
    from pcm_lib.world import World
    from services.runtime.node import layout_rng

    sc = load_scenario(HERE / f"{situation}.toml")
    setup = build(sc, condition, dict(PARAMS))
    initial = draw_layout(sc, setup.scene, layout_rng(4))
    world, minds = World(setup.scene, initial, setup.events), make_minds(setup, initial, 4)
    tracks = [Tracks.new(setup.scene.n_entities) for _ in minds]
    valence = {i: 0.0 for i in range(len(minds))}
    for t in range(40):
        world.apply_events(t)
        held, poses = world.held(t), world.poses.copy()
        decisions = []
        for i, mind in enumerate(minds):
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = mind.rng.bit_generator.state
            d = mind.step(t, poses[i], sightings(setup.scene, poses, i, tracks[i], setup.kinds),
                          {j: v for j, v in valence.items() if j != i}, hold=i in held)
            prob, own = mind.problem(), mind.beliefs.own.poses
            assert d.fe == subject_cost(prob, own[None, : setup.scene.n_agents])[0]
            view = view_fields(setup.scene, np.array([i]), own[None, i], own[None])
            mu = field_values(setup.scene, view, mind.prefs[i])[0]
            others = np.arange(setup.scene.n_entities) != i
            assert (d.mu[others] == mu[others]).all() and (d.sigma == view.sigma[0]).all()
            if i not in held:
                plain = plan_fast(prob, rng)
                assert (d.move, d.plan_fe) == (plain.move, plain.fe)
                assert rng.bit_generator.state == mind.rng.bit_generator.state
            decisions.append(d)
        for i, d in enumerate(decisions):
            world.apply_move(i, d.move)
        valence = {i: d.valence for i, d in enumerate(decisions)}
