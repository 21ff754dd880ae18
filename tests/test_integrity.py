"""A completed run happened as recorded, by the minds it names: each test makes one way the records can
disagree with what happened happen for real (real processes, a real Zenoh session on loopback, one agent's
process altered from outside by a wrapper in tests/fixtures) and checks that the launcher names the tick,
the agent and what is amiss, and does not call the run completed."""

from __future__ import annotations

import dataclasses
import subprocess
import time

import numpy as np
import pytest

from pcm_lib.scenario import build, draw_layout, load_scenario
from pcm_lib.trajectory import layout_rng
from services.agent.identity import mind_digest
from services.runtime.bus import open_router
from services.runtime.launcher import Launcher, service_argv
from services.runtime.procs import free_port
from services.runtime.summary import VOIDING, shortfall

from test_faults import ITERATIONS, ROOT, assert_bit_for_bit, kill, run_with_fault, spec_for, wrap_agent
from test_faults import scenario, undisturbed  # noqa: F401  (fixtures)

async def nothing(launcher) -> None:
    pass


def amiss(summary: dict) -> list[tuple[int, str, object]]:
    """(tick, field, value) of every voiding field of every incident."""
    return [(i["tick"], k, i[k]) for i in summary["incidents"] for k in VOIDING if i[k]]


@pytest.mark.parametrize("how", ["drop", "garble"])
def test_a_mind_record_lost_or_malformed_is_not_a_completed_run(tmp_path, scenario, undisturbed, monkeypatch, how):
    """agent1's mind record of tick 4 never reaches anyone (dropped), or arrives cut in half (rejected as
    malformed): its diagnostics came and the world applied its move, so the trajectory is the undisturbed
    one, but the tick's record is not whole."""
    wrap_agent(monkeypatch, "agent1", "tampered_message.py", "agent1", "4", "mind", how)
    s = spec_for(tmp_path, scenario, f"mind-{how}")
    rc, launcher, summary, rows = run_with_fault(s, nothing, 1)
    assert rc == 1 and not summary["completed"] and summary["ticks_completed"] == ITERATIONS
    assert amiss(summary) == [(4, "mind_unrecorded", ["agent1"])]
    assert_bit_for_bit(rows, undisturbed)


def test_a_move_applied_without_the_mind_s_diagnostics_is_not_a_completed_run(tmp_path, scenario, monkeypatch):
    """agent1's diagnostics of the last tick are lost on their way out; its move and mind record are not:
    the world plays every tick, and the summary names the tick and the agent whose diagnostics never came."""
    last = ITERATIONS - 1
    wrap_agent(monkeypatch, "agent1", "tampered_message.py", "agent1", str(last), "diagnostics", "drop")
    s = spec_for(tmp_path, scenario, "diagnostics-dropped")
    rc, launcher, summary, rows = run_with_fault(s, nothing, 1)
    assert rc == 1 and not summary["completed"] and summary["ticks_completed"] == ITERATIONS
    assert amiss(summary) == [(last, "unrecorded", ["agent1"])]
    assert rows[last]["agent1"] is None and all(r["agent1"] is not None for r in rows[:last])


def test_a_move_applied_other_than_the_recorded_decision_is_not_a_completed_run(tmp_path, scenario, monkeypatch):
    """agent1's move of tick 4 leaves its process changed to another move of the set: the world applies
    that one, while its diagnostics and mind record say what the mind chose.  The tick is named with both
    moves; the later ticks, decided from where the world put agent1, are recorded as they happened."""
    wrap_agent(monkeypatch, "agent1", "tampered_message.py", "agent1", "4", "move", "swap")
    s = spec_for(tmp_path, scenario, "move-swapped")
    rc, launcher, summary, rows = run_with_fault(s, nothing, 1)
    assert rc == 1 and not summary["completed"] and summary["ticks_completed"] == ITERATIONS
    [(tick, field, why)] = amiss(summary)
    chosen = rows[4]["agent1"]["move"]  # trajectory.json's row is the mind's record
    applied = "left" if chosen != "left" else "right"
    assert (tick, field) == (4, "misrecorded")
    assert why == {"agent1": f"the world applied {applied!r}, its diagnostics and mind record said {chosen!r}"}
    assert shortfall(ITERATIONS, ITERATIONS, summary["incidents"]) == (  # the launcher's one line on stderr
        f"1 tick without every agent's decision, a true record of it or a service (first 4, agent1: {why['agent1']})")


def test_records_of_a_mind_restarted_with_other_parameters_are_not_a_completed_run(tmp_path, scenario, monkeypatch):
    """agent1 is killed at tick 5 and its restart comes back with one model parameter changed (its name,
    run id and checkpoint as before): every tick it records from then on comes from a mind the run does
    not name, and the summary says so for each of them."""
    marker = tmp_path / "agent1-launched"
    wrap_agent(monkeypatch, "agent1", "restarted_otherwise.py", str(marker), "kappa=21.0")
    s = spec_for(tmp_path, scenario, "restarted-otherwise")
    rc, launcher, summary, rows = run_with_fault(s, kill("agent:agent1"), 5)
    assert summary["processes"]["agent:agent1"]["restarts"] == 1
    assert rc == 1 and not summary["completed"] and summary["ticks_completed"] == ITERATIONS
    foreign = [(t, why) for t, field, why in amiss(summary) if field == "foreign"]
    assert {field for _, field, _ in amiss(summary)} == {"foreign"}
    ticks = [t for t, _ in foreign]
    assert ticks == list(range(ticks[0], ITERATIONS)) and 4 <= ticks[0] <= 7
    assert all(list(why) == ["agent1"] and "came from a mind launched otherwise" in why["agent1"]
               for _, why in foreign)


def test_the_digest_tells_apart_every_parameter_a_mind_is_built_from(scenario):
    """mind_digest is the same for the same mind, and changes with each of dp, Pred, Scb, p, I^p, I^m,
    a model parameter, the prior, the seed and the planner."""
    sc = load_scenario(scenario)
    setup = build(sc, "dp3")
    initial = draw_layout(sc, setup.scene, layout_rng(0))
    base = mind_digest(setup, "agent1", initial, 0, "fast")
    assert base == mind_digest(build(sc, "dp3"), "agent1", initial.copy(), 0, "fast")
    spec = setup.specs[0]

    def with_spec(**change):
        return setup.model_copy(update={"specs": (dataclasses.replace(spec, **change), *setup.specs[1:])})

    others = [
        mind_digest(with_spec(dp=2), "agent1", initial, 0, "fast"),
        mind_digest(with_spec(pred=not spec.pred), "agent1", initial, 0, "fast"),
        mind_digest(with_spec(scb=not spec.scb), "agent1", initial, 0, "fast"),
        mind_digest(with_spec(prefs=np.where(spec.prefs == 0.5, 0.6, spec.prefs)), "agent1", initial, 0, "fast"),
        mind_digest(with_spec(ip=spec.ip + 0.5 * (1 - np.eye(len(spec.ip)))), "agent1", initial, 0, "fast"),
        mind_digest(with_spec(im=spec.im + 0.5 * (1 - np.eye(len(spec.im)))), "agent1", initial, 0, "fast"),
        mind_digest(build(sc, "dp3", {"kappa": 21.0}), "agent1", initial, 0, "fast"),
        mind_digest(setup, "agent1", initial + 0.001, 0, "fast"),
        mind_digest(setup, "agent1", initial, 1, "fast"),
        mind_digest(setup, "agent1", initial, 0, "reference"),
        mind_digest(setup, "agent2", initial, 0, "fast"),
    ]
    assert len({base, *others}) == len(others) + 1


def test_a_stale_agent_of_another_run_under_the_same_run_id_is_named(tmp_path, scenario, monkeypatch):
    """A second agent1 process is on the run's router (the same run id, the same agent; launched for seed 1,
    so with another prior and tie-breaking seed) when the world starts, and decides along with the run's
    own: each tick it records has agent1's records from a mind the run does not name, and a tick recorded
    by both has two different diagnostics."""
    port = free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    s = spec_for(tmp_path, scenario, "stale")
    stale: list[subprocess.Popen] = []
    argv_of = Launcher._argv

    def with_a_stale_agent(self, service, endpoint_, who=None):
        if service == "world":  # every service of the run is live: the stale agent joins them, then the world
            up = tmp_path / "stale-agent-up"
            argv = service_argv(dataclasses.replace(s, seed=1, out=tmp_path / "stale-agent"), "agent", endpoint)
            stale.append(subprocess.Popen(
                [argv[0], str(ROOT / "tests" / "fixtures" / "announced.py"), str(up), *argv[3:], "--agent", "agent1"],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            end = time.monotonic() + 120
            while not up.exists():
                assert time.monotonic() < end and stale[0].poll() is None, "the stale agent did not come up"
                time.sleep(0.05)
        return argv_of(self, service, endpoint_, who)

    monkeypatch.setattr(Launcher, "_argv", with_a_stale_agent)
    try:
        rc, launcher, summary, rows = run_with_fault(s, nothing, 1, connect=endpoint)
    finally:
        for p in stale:
            p.kill()
            p.wait()
        router.close()
    assert rc == 1 and not summary["completed"]
    assert all(list(why) == ["agent1"] for _, field, why in amiss(summary))
    foreign = {t: why["agent1"] for t, field, why in amiss(summary) if field == "foreign"}
    assert foreign and all("came from a mind launched otherwise" in w for w in foreign.values())
    assert all(t in foreign for t, _, _ in amiss(summary))  # nothing amiss without the stale agent's records
    two = {t: why["agent1"] for t, field, why in amiss(summary) if field == "misrecorded"}
    assert two and set(two) <= set(foreign)
    assert any("2 different diagnostics messages of the tick" in w for w in two.values())
