"""Separate minds over Zenoh: real processes, real sessions on loopback ports chosen at run time."""

from __future__ import annotations

import asyncio
import json
import signal
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pcm_lib import topics
from pcm_lib.messages import MoveMsg, ValenceMsg, WorldState
from pcm_lib.scenario import builtin_path, build, draw_layout, load_scenario
from pcm_lib.simulation import run as run_direct
from services.agent.service import AgentService
from services.runtime.bus import Hub, InProcBus, open_router, zenoh_config
from services.runtime.inproc import run_inproc
from services.runtime.launcher import Launcher
from services.runtime.procs import free_port
from services.runtime.node import RunSpec, layout_rng
from services.runtime.recorder import read_messages


def short_scenario(tmp_path: Path, name: str, iterations: int) -> str:
    """A built-in situation with fewer iterations, as a scenario file."""
    text = builtin_path(name).read_text()
    text = text.replace("iterations = 70", f"iterations = {iterations}", 1)
    path = tmp_path / f"{name}-{iterations}.toml"
    path.write_text(text)
    return str(path)


def direct_trajectory(scenario: str, condition: str, seed: int) -> list[dict]:
    sc = load_scenario(scenario)
    setup = build(sc, condition)
    recs = run_direct(setup, draw_layout(sc, setup.scene, layout_rng(seed)), seed)
    agents = setup.scene.names[: setup.scene.n_agents]
    return [{"tick": r.tick, "poses": {a: r.poses[i].tolist() for i, a in enumerate(agents)},
             **{a: {"fe": r.decisions[i].fe, "valence": r.decisions[i].valence, "move": r.decisions[i].move_name}
                for i, a in enumerate(agents)}} for r in recs]


def assert_same_trajectory(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x["tick"] == y["tick"]
        for agent in x["poses"]:
            np.testing.assert_allclose(x["poses"][agent], y["poses"][agent], rtol=0, atol=1e-12)
            assert x[agent]["move"] == y[agent]["move"], f"tick {x['tick']} {agent}"
            assert x[agent]["fe"] == pytest.approx(y[agent]["fe"], abs=1e-12)
            assert x[agent]["valence"] == pytest.approx(y[agent]["valence"], abs=1e-12)


def spec(tmp_path: Path, scenario: str, condition: str, seed: int, **kw) -> RunSpec:
    return RunSpec(scenario, condition, seed, f"t{seed}{condition}", tmp_path / "run", **kw)


def test_agent_declares_only_its_observation_and_valences():
    """The key expressions an agent declares reach nothing of another agent but its valence."""
    setup = build(load_scenario("situation3"), "def")
    initial = draw_layout(load_scenario("situation3"), setup.scene, np.random.default_rng(0))
    declared: list[str] = []

    class SpyBus(InProcBus):
        def subscribe(self, keyexpr, callback, *limits):
            declared.append(keyexpr)
            super().subscribe(keyexpr, callback, *limits)

    async def go():
        bus = SpyBus(Hub())
        AgentService(bus, "r1", setup, "agent1", initial, 0).declare()
        bus.close()

    asyncio.run(go())
    assert declared
    ke = [zenoh.KeyExpr(k) for k in declared]
    others_private = [topics.observation("r1", "agent2"), topics.move("r1", "agent2"),
                      topics.diagnostics("r1", "agent2"), topics.status("r1", "agent2"), topics.world_state("r1")]
    for k in ke:
        for private in others_private:
            assert not k.intersects(zenoh.KeyExpr(private)), f"{k} reaches {private}"
    assert set(declared) == {topics.observation("r1", "agent1"), topics.all_valences("r1")}
    assert any(k.intersects(zenoh.KeyExpr(topics.valence("r1", "agent2"))) for k in ke)


def test_inproc_services_reproduce_the_pure_loop(tmp_path):
    scenario = short_scenario(tmp_path, "situation3", 25)
    rc, rows = asyncio.run(run_inproc(spec(tmp_path, scenario, "def", 3), quiet=True))
    assert rc == 0
    assert_same_trajectory(rows, direct_trajectory(scenario, "def", 3))


def test_situation1_over_zenoh_in_separate_processes_matches_the_pure_loop(tmp_path):
    """70 iterations, world, perception, recorder and each agent in its own process."""
    s = spec(tmp_path, "situation1", "dp3", 2)
    rc = asyncio.run(Launcher(s, quiet=True).run())
    assert rc == 0
    summary = json.loads((s.out / "summary.json").read_text())
    assert summary["completed"] and summary["ticks_completed"] == 70
    pids = [p["pids"][0] for p in summary["processes"].values()]
    assert len(set(pids)) == 5  # recorder, perception, world, two agents
    assert all(p["exit_codes"] == [0] for p in summary["processes"].values())
    rows = json.loads((s.out / "trajectory.json").read_text())
    assert_same_trajectory(rows, direct_trajectory("situation1", "dp3", 2))
    msgs = list(read_messages(s.out / "run.mcap"))
    states = [json.loads(d) for t, sch, _, d in msgs if sch == "pcm.WorldState"]
    assert [st["tick"] for st in states] == list(range(71))
    assert {sch for _, sch, _, _ in msgs} >= {"pcm.WorldState", "pcm.Observation", "pcm.Move", "pcm.Valence",
                                              "pcm.Diagnostics", "pcm.Status"}


def test_false_belief_scene_over_zenoh_matches_the_pure_loop(tmp_path):
    scenario = short_scenario(tmp_path, "situation4", 34)
    s = spec(tmp_path, scenario, "fb", 1)
    assert asyncio.run(Launcher(s, quiet=True).run()) == 0
    assert_same_trajectory(json.loads((s.out / "trajectory.json").read_text()),
                           direct_trajectory(scenario, "fb", 1))


def test_every_transport_writes_the_same_trajectory_json_and_summary_layout(tmp_path):
    """`pcm run` direct, inproc and zenoh: trajectory.json equal to the last bit (scripted swaps, holds and
    turns included), summary.json with the same keys in the same order."""
    import subprocess
    import sys

    scenario = short_scenario(tmp_path, "situation4", 32)  # resets and holds at tick 28, the swap at 30
    outputs = {}
    for transport in ("direct", "inproc", "zenoh"):
        out = tmp_path / transport
        r = subprocess.run([sys.executable, "-m", "services.cli", "run", scenario, "--condition", "fb", "--seed", "1",
                            "--transport", transport, "--out", str(out)], capture_output=True, text=True,
                           cwd=Path(__file__).parent.parent, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        outputs[transport] = (json.loads((out / "summary.json").read_text()),
                              json.loads((out / "trajectory.json").read_text()))
    (sd, td), (si, ti), (sz, tz) = outputs["direct"], outputs["inproc"], outputs["zenoh"]
    assert len(td) == 32 and set(td[0]) == {"tick", "poses", "entities", "agent1", "agent2"}
    assert td == ti == tz
    assert td[30]["entities"]["cube1"][:2] == td[29]["entities"]["cube2"][:2]  # the swap opens tick 30
    for t in (28, 30):  # both agents put back where they started
        assert all(td[t]["poses"][a][:2] == td[0]["poses"][a][:2] for a in ("agent1", "agent2"))
    assert list(sd) == list(si) == list(sz)
    assert [s["transport"] for s in (sd, si, sz)] == ["direct", "inproc", "zenoh"]
    assert all(s["completed"] and s["ticks_completed"] == 32 and s["incidents"] == [] for s in (sd, si, sz))
    assert sd["endpoint"] is None and sz["endpoint"].startswith("tcp/127.0.0.1:")
    assert sd["recordings"] == [] and si["recordings"] and sz["recordings"]


async def _wait_for(predicate, timeout):
    end = asyncio.get_running_loop().time() + timeout
    while not predicate():
        assert asyncio.get_running_loop().time() < end, "timed out"
        await asyncio.sleep(0.05)


GARBAGE = [b"", b"\x00\xff\xfe", b"{", b'{"schema": "pcm.Move", "version": 1', b"[1, 2, 3]", b"null"]


def forged(run_id: str) -> list[tuple[str, bytes]]:
    """Decodable but wrong: other versions, out-of-range values, other runs, impostors."""
    ok = {"run_id": run_id, "tick": 1, "sender": "agent1", "agent": "agent1"}
    wrong_version = dict(json.loads(ValenceMsg.make(**ok, valence=0.1).encode()), version=99)
    return [
        (topics.valence(run_id, "agent1"), json.dumps(wrong_version).encode()),
        (topics.valence(run_id, "agent1"), ValenceMsg.make(**ok, valence=0.1).encode().replace(b"0.1", b"7.5")),
        (topics.valence(run_id, "agent2"), ValenceMsg.make(**ok, valence=0.1).encode()),  # agent1 on agent2's key
        (topics.move(run_id, "agent1"), MoveMsg.make(**ok, move="teleport").encode()),
        (topics.move(run_id, "agent2"), MoveMsg.make(**ok, move="stay").encode()),  # impostor
        (topics.move(run_id, "agent1"), MoveMsg.make(**dict(ok, run_id="another"), move="stay").encode()),
        (topics.world_state(run_id), WorldState.make(run_id=run_id, tick=1, sender="agent2", poses={}).encode()),
        (topics.world_state(run_id), b'{"schema": "pcm.WorldState", "version": 1, "run_id": "' + run_id.encode()
         + b'", "tick": 5, "sender": "world", "poses": {"agent1": [0, 0, "NaN"]}}'),
        (topics.observation(run_id, "agent1"), b'{"schema": "pcm.Observation", "version": 1}'),
    ]


def test_garbage_on_every_topic_is_rejected_counted_and_survived(tmp_path):
    port = free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    s = spec(tmp_path, "situation1", "dp1", 5)  # lockstep: the trajectory cannot depend on timing
    keys = [topics.world_state(s.run_id), topics.status(s.run_id, "world")] + [
        f(s.run_id, a) for a in ("agent1", "agent2")
        for f in (topics.observation, topics.move, topics.valence, topics.diagnostics)]

    async def go():
        launcher = Launcher(s, connect=endpoint, quiet=True)
        task = asyncio.ensure_future(launcher.run())
        with zenoh.open(zenoh_config(connect=endpoint)) as attacker:
            world_up = []
            watch = attacker.liveliness().declare_subscriber(topics.alive(s.run_id, "world"),
                                                             lambda smp: world_up.append(1), history=True)
            await _wait_for(lambda: world_up, 60)
            watch.undeclare()
            rounds = 0
            while not task.done():  # flood every topic for as long as the run lasts
                for key in keys:
                    for g in GARBAGE:
                        attacker.put(key, g)
                for key, payload in forged(s.run_id):
                    attacker.put(key, payload)
                rounds += 1
                await asyncio.sleep(0.02)
            assert rounds >= 3
            return await task

    try:
        rc = asyncio.run(go())
    finally:
        router.close()
    assert rc == 0
    summary = json.loads((s.out / "summary.json").read_text())
    assert summary["completed"]
    rejected = summary["messages_rejected"]
    for service in ("world", "perception", "agent1", "agent2"):
        assert rejected.get(service, 0) > 0, (service, rejected)
    assert summary["rejected_by_schema"]["world"]["pcm.Move"] >= 2 * len(GARBAGE) + 3  # a whole round
    assert_same_trajectory(json.loads((s.out / "trajectory.json").read_text()),
                           direct_trajectory("situation1", "dp1", 5))


def test_ctrl_c_stops_every_process_and_keeps_the_recording(tmp_path):
    import os
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "run", "situation1", "--condition", "dp2",
                             "--clock", "realtime", "--period", "0.1", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=Path(__file__).parent.parent)
    ckpt = out / "checkpoints" / "agent1.json"
    end = time.monotonic() + 60
    while not (ckpt.exists() and json.loads(ckpt.read_text())["mind"]["tick"] >= 10):
        assert time.monotonic() < end and proc.poll() is None
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(30) == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and not summary["completed"]
    for p in summary["processes"].values():
        for pid in p["pids"]:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    ticks = [json.loads(d)["tick"] for _, sch, _, d in read_messages(out / "run.mcap") if sch == "pcm.WorldState"]
    assert len(ticks) >= 10 and ticks == sorted(ticks)


def test_a_killed_recorder_leaves_a_readable_recording(tmp_path):
    s = spec(tmp_path, "situation1", "dp1", 12, clock="realtime", period_s=0.05)

    def on_disk(mcap: Path) -> int:  # the messages the file holds now (schemas alone are some 40 KB)
        return sum(1 for _ in read_messages(mcap)) if mcap.exists() and mcap.stat().st_size > 64 * 1024 else 0

    async def go():
        launcher = Launcher(s, quiet=True, max_restarts=0)
        task = asyncio.ensure_future(launcher.run())
        mcap = s.out / "run.mcap"
        await _wait_for(lambda: on_disk(mcap) > 50, 60)
        launcher.supervisor.procs["recorder"].process.send_signal(signal.SIGKILL)
        return await task

    assert asyncio.run(go()) == 1  # no restart allowed: the run fails at once; its recording stays
    from mcap.reader import make_reader

    with open(s.out / "run.mcap", "rb") as f:  # no summary, but a footer: the standard reader reads it linearly
        reader = make_reader(f)
        assert reader.get_summary() is None
        standard = [(c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    msgs = list(read_messages(s.out / "run.mcap"))
    assert [(t, d) for t, _, _, d in msgs] == standard
    ticks = [json.loads(d)["tick"] for _, sch, _, d in msgs if sch == "pcm.WorldState"]
    assert len(msgs) > 50 and ticks == list(range(len(ticks)))


@pytest.mark.parametrize("after_s", [0.0, 0.5])
def test_ctrl_c_while_the_run_starts_is_an_interruption_not_a_failure(tmp_path, after_s):
    """The terminal's Ctrl-C reaches the whole process group, children still importing included
    (sent ``after_s`` after the launcher says where its router listens, as it starts the services)."""
    import os
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "run", "situation1", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            cwd=Path(__file__).parent.parent)
    head = [proc.stdout.readline() for _ in range(2)]
    assert head[1].startswith("# router "), head
    time.sleep(after_s)
    assert proc.poll() is None
    os.killpg(proc.pid, signal.SIGINT)
    rest, stderr = proc.communicate(timeout=60)
    stdout = "".join(head) + rest
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and not summary["completed"]
    assert summary["failure"] is None, summary["failure"]
    last = stdout.splitlines()[-1]
    assert ("run.mcap" in last) == (out / "run.mcap").exists(), last
    for p in summary["processes"].values():
        for pid in p["pids"]:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
