"""The experiment's metrics, to the last digit, against trials recorded before its speed-ups.

``fixtures/speed/trials.json`` holds the metric rows of two trials of every
condition of the four situations, made by ``fixtures/speed/make_fixture.py``
with every ModelParams field pinned and with copies of the scenario files, so
the comparison stays valid whatever the defaults or the built-in scenarios
become.  Equality is exact: a faster path must compute the same floats.
"""

import json
from pathlib import Path

import pytest

from services.experiment import run_trial

HERE = Path(__file__).parent / "fixtures" / "speed"
FIXTURE = json.loads((HERE / "trials.json").read_text())
SPEC = FIXTURE["spec"]
PARAMS = tuple(SPEC["params"].items())


def _same(run: dict, rows: list[list]) -> None:
    names = run["columns"]
    assert len(rows) == len(run["rows"])
    for want, got in zip(run["rows"], rows):
        got = dict(zip(names, got))  # extra columns a newer experiment adds are not compared
        for name, value in zip(names, want):
            if isinstance(value, float) and value != value:  # NaN (no decision recorded)
                assert got[name] != got[name], (run["situation"], run["condition"], run["trial"], name)
            else:
                assert got[name] == value, (run["situation"], run["condition"], run["trial"], want[3], name)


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

