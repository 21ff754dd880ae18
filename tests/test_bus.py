"""Separate minds over Zenoh: real processes, real sessions on loopback ports chosen at run time."""

from __future__ import annotations

import asyncio
import json
import signal
import tomllib
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pcm_lib import topics
from pcm_lib.messages import MoveMsg, ValenceMsg, WorldState
from pcm_lib.scenario import builtin_path, build, draw_layout, load_scenario
from pcm_lib.simulation import run as run_direct
from services.agent.service import AgentService
from services.bus import Hub, InProcBus, zenoh_config
from services.launcher import Launcher, free_port, open_router, run_inproc
from services.node import RunSpec, layout_rng
from services.recorder import read_messages
from services.security import credentials_text, router_acl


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
        def subscribe(self, keyexpr, callback):
            declared.append(keyexpr)
            super().subscribe(keyexpr, callback)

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


def test_router_access_control_stops_impersonation_and_wrong_passwords(tmp_path):
    port = free_port()
    creds = tmp_path / "credentials.txt"
    creds.write_text(credentials_text({"agent1": "pw-1", "agent2": "pw-2", "world": "pw-w"}))
    cfg = zenoh_config(listen=f"tcp/127.0.0.1:{port}", mode="router")
    cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": "router", "password": "pw-r",
                                                         "dictionary_file": str(creds)}))
    cfg.insert_json5("access_control", json.dumps(router_acl(["agent1", "agent2"])))
    endpoint = f"tcp/127.0.0.1:{port}"
    import time

    with zenoh.open(cfg):
        world = zenoh.open(zenoh_config(connect=endpoint, user="world", password="pw-w"))
        agent1 = zenoh.open(zenoh_config(connect=endpoint, user="agent1", password="pw-1"))
        got, snooped = [], []
        subs = [world.declare_subscriber("pcm/r/**", lambda smp: got.append(str(smp.key_expr))),
                agent1.declare_subscriber(topics.observation("r", "agent2"), lambda smp: snooped.append(1))]
        time.sleep(0.5)
        agent1.put(topics.move("r", "agent1"), b"own")
        agent1.put(topics.move("r", "agent2"), b"forged")
        agent1.put(topics.valence("r", "agent2"), b"forged")
        agent1.put(topics.world_state("r"), b"forged")
        world.put(topics.observation("r", "agent2"), b"private")
        time.sleep(0.5)
        assert topics.move("r", "agent1") in got
        assert topics.move("r", "agent2") not in got
        assert topics.valence("r", "agent2") not in got
        assert got.count(topics.world_state("r")) == 0
        assert snooped == []  # an agent cannot read another's observations
        for sub in subs:
            sub.undeclare()
        agent1.close()
        world.close()
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(connect=endpoint, user="agent1", password="wrong")).close()


def test_compose_deployment_lists_the_launcher_services():
    yaml = pytest.importorskip("yaml")
    compose = yaml.safe_load((Path(__file__).parent.parent / "compose" / "docker-compose.yml").read_text())
    services = compose["services"]
    sc = tomllib.loads(builtin_path("situation1").read_text())
    agents = [e["name"] for e in sc["entities"] if e["kind"] == "agent"]
    from services.launcher import launched_services

    launched = {(agent or kind): kind for _, kind, agent in launched_services(agents)}
    assert set(services) - {"router"} == set(launched)
    for name, kind in launched.items():
        cmd = services[name]["command"]
        assert cmd[cmd.index("--service") + 1] == kind
        assert "--connect" in cmd
        if kind == "agent":
            assert cmd[cmd.index("--agent") + 1] == name
            assert cmd[cmd.index("--user") + 1] == name
    router = json.loads((Path(__file__).parent.parent / "compose" / "zenoh" / "router.json5").read_text())
    assert router["access_control"] == router_acl(agents)
    assert router["mode"] == "router" and router["transport"]["auth"]["usrpwd"]["dictionary_file"]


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
    s = spec(tmp_path, "situation1", "dp1", 6, clock="realtime", period_s=0.05)

    async def go():
        launcher = Launcher(s, quiet=True, max_restarts=0)
        task = asyncio.ensure_future(launcher.run())
        mcap = s.out / "run.mcap"
        await _wait_for(lambda: mcap.exists() and mcap.stat().st_size > 64 * 1024, 60)
        launcher.procs["recorder"].process.send_signal(signal.SIGKILL)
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
