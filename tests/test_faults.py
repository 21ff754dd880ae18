"""Faults against the undisturbed run: each test disturbs a real run (real processes, a real Zenoh
session on loopback) and compares what comes out with the run nobody disturbed.

The undisturbed run is the pure loop (``pcm_lib.simulation``): test_bus shows the distributed
run equals it, so a disturbed run that equals it equals the undisturbed distributed run.
Situation 1 is cut to a few iterations (a scenario file) to keep each test to seconds.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pcm_lib.scenario import build, load_scenario
from pcm_lib.visibility import Tracks, sightings
from services.cli import main as pcm_main
from services.runtime.bus import open_router
from services.runtime.launcher import Launcher
from services.runtime.procs import free_port
from services.runtime.node import RunSpec
from services.runtime.recorder import read_messages, recording_files
from services.tools.inspection import load_trajectory

from test_bus import direct_trajectory, short_scenario  # noqa: E402

ROOT = Path(__file__).parent.parent
ITERATIONS = 14


def assert_bit_for_bit(rows: list[dict], undisturbed: list[dict]) -> None:
    """Same ticks, poses, moves, free energies and valences, to the last bit."""
    assert [r["tick"] for r in rows] == [r["tick"] for r in undisturbed]
    for got, want in zip(rows, undisturbed):
        for agent, pose in want["poses"].items():
            assert got["poses"][agent] == pose, f"tick {got['tick']} pose of {agent}"
            assert got[agent] == want[agent], f"tick {got['tick']} {agent}"


async def _until(predicate, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        await asyncio.sleep(0.02)


def run_with_fault(spec: RunSpec, fault, at_tick: int, **launcher_kw) -> tuple[int, Launcher, dict, list[dict]]:
    """Run ``spec``; when the world state of ``at_tick`` is heard, ``await fault(launcher)``."""

    async def go():
        launcher = Launcher(spec, quiet=True, **launcher_kw)
        task = asyncio.ensure_future(launcher.run())
        await _until(lambda: at_tick in launcher.state_times or task.done())
        assert not task.done(), "the run ended before the fault"
        await fault(launcher)
        return await task, launcher

    rc, launcher = asyncio.run(go())
    summary = json.loads((spec.out / "summary.json").read_text())
    rows = json.loads((spec.out / "trajectory.json").read_text())
    return rc, launcher, summary, rows


def kill(name: str, sig: int = signal.SIGKILL):
    async def fault(launcher: Launcher) -> None:
        launcher.supervisor.procs[name].process.send_signal(sig)
    return fault


@pytest.fixture
def scenario(tmp_path) -> str:
    return short_scenario(tmp_path, "situation1", ITERATIONS)


@pytest.fixture
def undisturbed(scenario) -> list[dict]:
    return direct_trajectory(scenario, "dp3", 0)


def spec_for(tmp_path: Path, scenario: str, name: str, **kw) -> RunSpec:
    return RunSpec(scenario, "dp3", 0, name, tmp_path / name, **kw)


def test_killed_agent_restarts_rejoins_and_the_run_completes(tmp_path, scenario, undisturbed):
    """kill -9 agent1 at tick 5: restarted, resumed from its checkpoint, waited for: the same run."""
    s = spec_for(tmp_path, scenario, "kill-agent")
    rc, launcher, summary, rows = run_with_fault(s, kill("agent:agent1"), 5)
    assert rc == 0 and summary["completed"], summary
    agent = summary["processes"]["agent:agent1"]
    assert agent["restarts"] == 1 and len(agent["pids"]) == 2 and agent["exit_codes"][0] == -signal.SIGKILL
    assert [o["service"] for o in summary["outages"]] == ["agent1"] and summary["outages"][0]["came_back"]
    assert all(not i["no_decision"] for i in summary["incidents"])
    assert_bit_for_bit(rows, undisturbed)
    moves = [json.loads(d) for _, sch, _, d in read_messages(s.out / "run.mcap") if sch == "pcm.Move"]
    assert {m["tick"] for m in moves if m["agent"] == "agent1"} == set(range(ITERATIONS))
    assert_bit_for_bit(load_trajectory(s.out / "run.mcap").json_rows(), undisturbed)  # repeats read as once


def wrap_agent(monkeypatch, agent: str, fixture: str, *args: str) -> None:
    """Launch every process of ``agent`` through ``tests/fixtures/<fixture>`` with ``args`` before its
    command line: a wrapper that alters that process alone, from outside the service's code."""
    argv_of = Launcher._argv

    def wrapped_argv(self, service, endpoint, who=None):
        argv = argv_of(self, service, endpoint, who)
        if who != agent or service != "agent":
            return argv
        assert argv[1:3] == ["-m", "services.cli"]
        return [argv[0], str(ROOT / "tests" / "fixtures" / fixture), *args] + argv[3:]

    monkeypatch.setattr(Launcher, "_argv", wrapped_argv)


def hold_before(monkeypatch, tmp_path: Path, agent: str, tick: int, kind: str = "diagnostics") -> Path:
    """Launch ``agent``'s first process held part-way through saying ``tick``: before its message ``kind``
    of it (``diagnostics``: nothing of the tick has gone out; ``mind``: its diagnostics have; ``move``: its
    diagnostics, mind and valence have) (fixtures/held_before_record.py); the file that exists once it is
    held."""
    marker = tmp_path / f"held-{agent}"
    wrap_agent(monkeypatch, agent, "held_before_record.py", agent, str(tick), kind, str(marker))
    return marker


@pytest.mark.parametrize("held_at", ["diagnostics", "mind", "move"])
def test_an_agent_killed_part_way_through_saying_its_tick_says_it_all_when_it_is_back(
        tmp_path, scenario, undisturbed, monkeypatch, held_at):
    """agent1 is held part-way through saying tick 6 (before its diagnostics, its mind or its move) and
    killed there.  Its record goes out before its move, so the world is still waiting for the move;
    restarted, the agent resumes and says tick 6 again, all of it, in order: the world applies the move
    within the deadline, the recording holds every tick's diagnostics and mind of the undisturbed run,
    what had gone out of tick 6 twice (a repeat), and what reads the recording (``pcm inspect``'s
    trajectory) gives the undisturbed rows."""
    held_tick = 6
    marker = hold_before(monkeypatch, tmp_path, "agent1", held_tick, held_at)

    async def fault(launcher: Launcher) -> None:
        await _until(marker.exists)
        assert held_tick + 1 not in launcher.state_times, "the world ended the tick without agent1's move"
        await kill("agent:agent1")(launcher)

    s = spec_for(tmp_path, scenario, "kill-part-way")
    rc, launcher, summary, rows = run_with_fault(s, fault, held_tick)
    assert summary["processes"]["agent:agent1"]["restarts"] == 1
    assert rc == 0 and summary["completed"], summary
    assert_bit_for_bit(rows, undisturbed)
    recorded = [(sch, json.loads(d)) for _, sch, _, d in read_messages(s.out / "run.mcap")]
    of_agent1 = {sch: [m["tick"] for s_, m in recorded if s_ == sch and m["agent"] == "agent1"]
                 for sch in ("pcm.Move", "pcm.Diagnostics", "pcm.Mind")}
    for sch, ticks in of_agent1.items():
        assert set(ticks) == set(range(ITERATIONS)), sch
    said_twice = {"pcm.Move": 1, "pcm.Diagnostics": 1 if held_at == "diagnostics" else 2,
                  "pcm.Mind": 2 if held_at == "move" else 1}
    assert {sch: ticks.count(held_tick) for sch, ticks in of_agent1.items()} == said_twice
    of_tick = [(sch, d) for _, sch, _, d in read_messages(s.out / "run.mcap") if sch in said_twice
               and json.loads(d)["agent"] == "agent1" and json.loads(d)["tick"] == held_tick]
    assert len(set(of_tick)) == len(said_twice), "a repeat is not the same bytes"
    assert_bit_for_bit(load_trajectory(s.out / "run.mcap").json_rows(), undisturbed)


def test_an_agent_held_before_its_record_has_its_move_never_applied(tmp_path, scenario, monkeypatch):
    """agent1 is held before its diagnostics of the last tick until the run is over: its record goes out
    before its move, so the world never applies a move whose record did not go out; the tick ends at the
    deadline without agent1's decision, and the summary names the tick and the agent."""
    last = ITERATIONS - 1
    marker = hold_before(monkeypatch, tmp_path, "agent1", last)

    async def nothing(launcher: Launcher) -> None:
        pass

    s = spec_for(tmp_path, scenario, "held-at-the-end", deadline_s=3.0)
    rc, launcher, summary, rows = run_with_fault(s, nothing, 1)
    assert marker.exists()
    assert rc == 1 and not summary["completed"] and summary["ticks_completed"] == ITERATIONS
    assert [(i["tick"], i["no_decision"]) for i in summary["incidents"]] == [
        (last, {"agent1": "no move before the deadline"})]
    assert all(not i["unrecorded"] and not i["mind_unrecorded"] and not i["misrecorded"]
               for i in summary["incidents"])
    assert rows[last]["agent1"] is None and all(r["agent1"] is not None for r in rows[:last])


def test_killed_perception_is_restarted_resumes_and_the_run_is_the_same(tmp_path):
    """The false-belief scene, where perception tracks look-alike cubes: killed after the swap (tick 31),
    a perception that started afresh would give the cubes new track ids; the resumed one goes on."""
    scenario = short_scenario(tmp_path, "situation4", 40)
    s = RunSpec(scenario, "fb", 1, "kill-perception", tmp_path / "kill-perception")
    rc, launcher, summary, rows = run_with_fault(s, kill("perception"), 31)
    assert rc == 0 and summary["completed"], summary
    assert summary["processes"]["perception"]["restarts"] == 1
    assert [o["service"] for o in summary["outages"]] == ["perception"]
    assert_bit_for_bit(rows, direct_trajectory(scenario, "fb", 1))
    # every observation recorded is what an undisturbed perception sends: the same look-alike track ids
    recorded = [(sch, json.loads(d)) for _, sch, _, d in read_messages(s.out / "run.mcap")]
    states = {m["tick"]: m for sch, m in recorded if sch == "pcm.WorldState"}
    sent = {(m["agent"], m["tick"]): m["sightings"] for sch, m in recorded if sch == "pcm.Observation"}
    setup = build(load_scenario(scenario), "fb")
    names = list(setup.scene.names)
    tracks = [Tracks.new(setup.scene.n_entities) for _ in range(setup.scene.n_agents)]
    for t in range(40):
        poses = np.array([states[t]["poses"][n] for n in names])
        for i, agent in enumerate(names[: setup.scene.n_agents]):
            want = [(None if x.entity is None else names[x.entity], x.kind, x.track)
                    for x in sightings(setup.scene, poses, i, tracks[i], setup.kinds)]
            assert [(x["entity"], x["kind"], x["track"]) for x in sent[agent, t]] == want, (agent, t)
    assert any(x["track"] for obs in sent.values() for x in obs)  # look-alikes were tracked


def test_killed_recorder_is_restarted_and_the_world_waits_for_it(tmp_path, scenario, undisturbed):
    """The world does not play on without a recorder: the restarted one continues into run.1.mcap from
    the tick it rejoined in (the world repeats its state, perception its observations, agents what they
    said), a tick or two after the kill, and records every tick from there to the end.  (What the killed
    one had not yet written, its open chunk, is lost: docs/bus.md.)"""
    s = spec_for(tmp_path, scenario, "kill-recorder")
    killed_at: list[int] = []

    async def fault(launcher: Launcher) -> None:
        killed_at.append(max(launcher.state_times))
        await kill("recorder")(launcher)

    rc, launcher, summary, rows = run_with_fault(s, fault, 5)
    assert rc == 0 and summary["completed"], summary
    assert summary["processes"]["recorder"]["restarts"] == 1
    assert all(not i["waited_in_vain"] for i in summary["incidents"])
    assert_bit_for_bit(rows, undisturbed)
    assert [f.name for f in recording_files(s.out / "run.mcap")] == ["run.mcap", "run.1.mcap"]
    recorded = [json.loads(d) for key, _, _, d in read_messages(s.out / "run.1.mcap")
                if key.startswith("pcm/")]  # the continuation alone; the bus, not derived channels
    states = {m["tick"] for m in recorded if m["schema"] == "pcm.WorldState"}
    moves = {(m["agent"], m["tick"]) for m in recorded if m["schema"] == "pcm.Move"}
    rejoined = min(states)
    assert rejoined <= killed_at[0] + 3  # without the wait the run would be over before it was back
    assert states == set(range(rejoined, ITERATIONS + 1))
    assert {(a, t) for a in ("agent1", "agent2") for t in range(rejoined, ITERATIONS)} <= moves


def test_stopped_agent_rejoins_and_the_ticks_it_missed_are_listed(tmp_path, scenario):
    """SIGSTOP agent1 for 15 s (past its session's lease) with a 1.5 s deadline: the world waits for it
    until the deadline each tick and lists those ticks as missing its decision; after SIGCONT its session
    comes back and it decides again.  Not every tick had its decision: exit 1, not completed."""
    s = spec_for(tmp_path, short_scenario(tmp_path, "situation1", 24), "stop-agent", deadline_s=1.5)

    async def fault(launcher: Launcher) -> None:
        victim = launcher.supervisor.procs["agent:agent1"].process
        victim.send_signal(signal.SIGSTOP)
        await asyncio.sleep(15)
        victim.send_signal(signal.SIGCONT)

    rc, launcher, summary, rows = run_with_fault(s, fault, 3)
    assert rc == 1 and not summary["completed"]
    missed = [i["tick"] for i in summary["incidents"] if "agent1" in i["no_decision"]]
    assert len(missed) >= 5 and missed == list(range(missed[0], missed[-1] + 1)) and missed[0] >= 3
    assert all("agent2" not in i["no_decision"] for i in summary["incidents"])
    assert missed[-1] < 23 and all(r["agent1"] is not None for r in rows if r["tick"] > missed[-1])
    assert summary["processes"]["agent:agent1"]["restarts"] == 0  # the same process came back
    assert summary["ticks_completed"] == 24 and summary["failure"] is None


def test_a_process_with_no_restart_left_fails_the_run_at_once(tmp_path, scenario):
    s = spec_for(tmp_path, scenario, "no-restart")
    rc, launcher, summary, rows = run_with_fault(s, kill("agent:agent2"), 4, max_restarts=0)
    assert rc == 1 and not summary["completed"]
    assert summary["failure"].startswith("agent:agent2 killed by signal 9 with no restart left")
    assert summary["ticks_completed"] <= 6  # promptly: the world did not play on without it
    assert "world" in summary["processes"] and summary["processes"]["world"]["exit_codes"] != [0]


def test_a_process_that_crashes_on_restart_fails_the_run_at_once(tmp_path, scenario):
    """A restarted agent whose checkpoint is unreadable dies before it joins: not restarted again."""
    s = spec_for(tmp_path, scenario, "crash-on-start")

    async def fault(launcher: Launcher) -> None:
        victim = launcher.supervisor.procs["agent:agent1"].process
        victim.send_signal(signal.SIGSTOP)  # so it cannot write its checkpoint again
        # kill() returns before the victim has stopped: a thread inside a syscall (the rename that
        # installs a fresh checkpoint) finishes it first, and could put a good checkpoint back over ours
        await _until(lambda: _stopped(victim.pid))
        (s.out / "checkpoints" / "agent1.json").write_text("{not json")
        victim.send_signal(signal.SIGKILL)

    rc, launcher, summary, rows = run_with_fault(s, fault, 4)
    assert rc == 1 and not summary["completed"]
    assert summary["failure"].startswith("agent:agent1 exited with 1 before joining the run")
    assert summary["processes"]["agent:agent1"]["restarts"] == 1
    assert summary["ticks_completed"] <= 6


def _stopped(pid: int) -> bool:
    """Every thread of ``pid`` is stopped (state T in /proc): it runs no more code, finishes no more syscall."""
    states = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            states.append((task / "stat").read_text().rsplit(")", 1)[1].split()[0])
        except FileNotFoundError:  # a thread that has just ended
            pass
    return bool(states) and all(st in ("T", "t") for st in states)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat").read_text() if Path(f"/proc/{pid}/stat").exists() else ""
    return bool(stat) and stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.parametrize("robot", [False, True], ids=["simulated", "with-a-simulated-cozmo"])
def test_nothing_outlives_a_killed_launcher(tmp_path, scenario, robot):
    """SIGKILL of the launcher: every child (recorder, perception, agents, world; a robot's gateway and
    the simulated Cozmo behind it) is gone within 2 s."""
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "services.cli", "run", scenario, "--condition", "dp3", "--out", str(out),
            "--deadline", "30"]
    if robot:
        robots = tmp_path / "robots.toml"
        robots.write_text('[robots.cozmo1]\nbody = "agent1"\nfake = true\nseed = 2\n')
        argv += ["--robots", str(robots)]
    launcher = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        ckpt = out / "checkpoints" / "agent1.json"
        end = time.monotonic() + 180
        while not (ckpt.exists() and len(_children(launcher.pid)) == (7 if robot else 5)):
            assert time.monotonic() < end and launcher.poll() is None
            time.sleep(0.05)
        children = _children(launcher.pid)
        names = {c: " ".join(Path(f"/proc/{c}/cmdline").read_text().split("\0")[2:7]) for c in children}
        launcher.kill()
        launcher.wait()
        end = time.monotonic() + 2.0
        while any(_alive(c) for c in children) and time.monotonic() < end:
            time.sleep(0.02)
        assert {c: names[c] for c in children if _alive(c)} == {}
    finally:
        if launcher.poll() is None:
            launcher.kill()


@pytest.mark.parametrize("run_id", ["*", "**", "$*", "a*", "a/b", "a?", "a#", "", "é", "a b", "a\n", "x" * 65])
def test_run_ids_that_are_not_plain_chunks_are_refused(run_id, tmp_path, capsys):
    rc = pcm_main(["run", "situation1", "--run-id", run_id, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: --run-id")
    assert not (tmp_path / "run").exists()


def test_two_runs_on_one_router_stay_apart_and_a_live_run_id_is_refused(tmp_path, scenario, capsys):
    """Two runs (seeds 0 and 1) on one router at once: each trajectory and recording is its own; a third
    launcher with a run id that is live is refused before it starts anything."""
    port = free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    a = RunSpec(scenario, "dp3", 0, "run-a", tmp_path / "a")
    b = RunSpec(scenario, "dp3", 1, "run-b", tmp_path / "b")
    again = RunSpec(scenario, "dp3", 0, "run-a", tmp_path / "again")

    async def go():
        la, lb = Launcher(a, connect=endpoint, quiet=True), Launcher(b, connect=endpoint, quiet=True)
        ta, tb = asyncio.ensure_future(la.run()), asyncio.ensure_future(lb.run())
        await _until(lambda: 2 in la.state_times)
        refused = await Launcher(again, connect=endpoint, quiet=True).run()
        return refused, await ta, await tb

    try:
        refused, rc_a, rc_b = asyncio.run(go())
    finally:
        router.close()
    err = capsys.readouterr().err
    assert refused == 2 and "error: run id 'run-a' is live on" in err
    assert not (tmp_path / "again").exists()
    assert rc_a == 0 and rc_b == 0
    for s in (a, b):
        assert_bit_for_bit(json.loads((s.out / "trajectory.json").read_text()),
                           direct_trajectory(scenario, "dp3", s.seed))
        recorded = [(key, d) for key, _, _, d in read_messages(s.out / "run.mcap") if key.startswith("pcm/")]
        assert recorded and {key.split("/")[1] for key, _ in recorded} == {s.run_id}
        assert {json.loads(d)["run_id"] for _, d in recorded} == {s.run_id}
