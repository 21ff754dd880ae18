"""Run integrity against an adversary: authentication, the per-run ACL, sender checks, ticks, sizes.

Real routers and sessions on loopback ports chosen at run time; a whole `pcm run` in its
own processes for the end-to-end tests.  What the router refuses is observed by an
``auditor``: a test-only user added to the run's ACL that may hear every key of every run.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from pcm_lib import limits, topics
from pcm_lib.messages import MoveMsg, Observation, Status, ValenceMsg, WorldState
from services.runtime.bus import BusError, Hub, InProcBus, ZenohBus, zenoh_config
from services.runtime.procs import free_port
from services.runtime.node import RunSpec, resolve
from services.perception.service import PerceptionService
from services.runtime.security import (RunCredentials, read_credentials, router_acl, router_config, run_router_config,
                               run_users, user_rights)
from services.runtime.recorder import read_messages
from test_bus import direct_trajectory  # noqa: E402  (the pure loop's trajectory, the oracle)

ROOT = Path(__file__).parent.parent
AGENTS = ["agent1", "agent2"]


def assert_same_trajectory(run: list[dict], oracle: list[dict]) -> None:
    assert len(run) == len(oracle)
    for x, y in zip(run, oracle):
        assert x["tick"] == y["tick"]
        for a in AGENTS:
            np.testing.assert_allclose(x["poses"][a], y["poses"][a], rtol=0, atol=1e-12)
            assert x[a]["move"] == y[a]["move"], (x["tick"], a)
            assert x[a]["fe"] == pytest.approx(y[a]["fe"], abs=1e-12)


def every_key(run: str, robots: list[str]) -> list[str]:
    keys = [topics.world_state(run), topics.robot_heartbeat(run), topics.robot_stop(run), topics.ESTOP]
    keys += [f(run, a) for a in AGENTS for f in (topics.observation, topics.move, topics.valence, topics.diagnostics,
                                                 topics.mind)]
    keys += [f(run, b) for b in robots for f in (topics.robot_command, topics.robot_outcome, topics.robot_pose)]
    keys += [topics.status(run, u) for u in run_users(AGENTS, robots) if u not in ("view", "estop")]
    return keys


def test_acl_publishers_are_exactly_the_keys_senders():
    """The ACL and the consumers' sender checks are one fact: topics.senders_of."""
    robots = ["agent1"]
    for key in every_key("r1", robots):
        allowed = {u for u in run_users(AGENTS, robots)
                   if any(zenoh.KeyExpr(p).includes(zenoh.KeyExpr(key)) for p in user_rights("r1", u, AGENTS, robots)[0])}
        assert allowed == set(topics.senders_of(key)) - {"replay"}, key
    acl = json.dumps(router_acl("r1", AGENTS, robots))
    assert "pcm/*" not in acl and "pcm/**" not in acl  # every rule names the run


def acl_router(tmp_path: Path, run: str, robots: list[str] = ()):
    """A run's router (as the launcher opens it) plus the auditor; returns (router, endpoint, creds)."""
    creds = RunCredentials.generate(tmp_path / "credentials", AGENTS, list(robots))
    creds.passwords["auditor"] = "auditor-pw"
    creds.files["router"].write_text(creds.files["router"].read_text() + "auditor:auditor-pw\n")
    port = free_port()
    cfg = run_router_config(f"tcp/127.0.0.1:{port}", run, AGENTS, list(robots), creds.files["router"])
    acl = router_acl(run, AGENTS, list(robots))
    acl["rules"] += [{"id": "audit", "permission": "allow", "flows": ["ingress", "egress"],
                      "messages": ["declare_subscriber", "put"], "key_exprs": ["**"]}]
    acl["subjects"].append({"id": "auditor", "usernames": ["auditor"]})
    acl["policies"].append({"rules": ["audit"], "subjects": ["auditor"]})
    cfg.insert_json5("access_control", json.dumps(acl))
    return zenoh.open(cfg), f"tcp/127.0.0.1:{port}", creds


def test_router_refuses_clients_and_peers_without_the_run_s_credentials(tmp_path):
    router, endpoint, creds = acl_router(tmp_path, "r1")
    got = []
    try:
        auditor = zenoh.open(zenoh_config(connect=endpoint, **creds.client("auditor")))
        sub = auditor.declare_subscriber("pcm/r1/**", lambda s: got.append(str(s.key_expr)))
        wrong = ({}, {"user": "agent1", "password": "wrong"}, {"user": "nobody", "password": "x"},
                 {"user": "agent1", "password": creds.passwords["agent2"]})
        for kw in wrong:
            with pytest.raises(BusError, match="refused"):
                ZenohBus(zenoh_config(connect=endpoint, **kw), asyncio.new_event_loop())
            try:  # a peer's session opens on its own, but the router does not let it in
                peer = zenoh.open(zenoh_config(connect=endpoint, mode="peer", **kw))
            except zenoh.ZError:
                continue
            time.sleep(0.3)
            for _ in range(3):
                peer.put(topics.move("r1", "agent1"), b"intruder")
            time.sleep(0.3)
            peer.close()
        zenoh.open(zenoh_config(connect=endpoint, **creds.client("agent1"))).close()
        assert got == []
        sub.undeclare()
        auditor.close()
    finally:
        router.close()


def test_each_credential_publishes_only_its_own_keys_of_its_own_run(tmp_path):
    """Declared publishers (as the services use them), three samples each: every sample of an
    allowed key arrives, none of a forbidden one; spectators publish nothing; estop only the stop."""
    run, robots = "r1", ["agent1"]
    router, endpoint, creds = acl_router(tmp_path, run, robots)
    got: list[tuple[str, bytes]] = []
    sessions = {}
    try:
        auditor = zenoh.open(zenoh_config(connect=endpoint, **creds.client("auditor")))
        subs = [auditor.declare_subscriber(k, lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
                for k in (f"pcm/{run}/**", "pcm/r2/**", topics.ESTOP)]
        time.sleep(0.3)
        keys = list(dict.fromkeys(every_key(run, robots) + every_key("r2", robots)))  # r2: another run's
        expect = set()
        pubs = []
        for user in run_users(AGENTS, robots):
            sessions[user] = zenoh.open(zenoh_config(connect=endpoint, **creds.client(user)))
            for key in keys:
                pubs.append((user, key, sessions[user].declare_publisher(key)))
                if user in topics.senders_of(key) and key.startswith((f"pcm/{run}/", topics.ESTOP)):
                    expect.add((key, user))
        time.sleep(0.5)
        for i in range(3):
            for user, key, pub in pubs:
                pub.put(f"{user}#{i}".encode())
            time.sleep(0.1)
        time.sleep(0.5)
        seen = {(k, p.decode().split("#")[0]) for k, p in got}
        assert seen == expect
        for key, user in expect:  # every sample, not only the first
            assert sorted(p for k, p in got if k == key and p.startswith(f"{user}#".encode())) == [
                f"{user}#{i}".encode() for i in range(3)]
        assert not any(u == "view" for _, u in seen)
        assert {k for k, u in seen if u == "estop"} == {topics.ESTOP}
        assert {k for k, u in seen if u == "agent1"} == {topics.move(run, "agent1"), topics.valence(run, "agent1"),
                                                         topics.diagnostics(run, "agent1"), topics.mind(run, "agent1"),
                                                         topics.status(run, "agent1")}
        for _, _, pub in pubs:
            pub.undeclare()
        for sub in subs:
            sub.undeclare()
        auditor.close()
    finally:
        for s in sessions.values():
            s.close()
        router.close()


def test_credentials_hear_only_what_their_service_needs(tmp_path):
    run = "r1"
    router, endpoint, creds = acl_router(tmp_path, run)
    heard: dict[str, list[str]] = {}
    sessions, subs = [], []
    try:
        for user in ("agent1", "view", "estop"):
            s = zenoh.open(zenoh_config(connect=endpoint, **creds.client(user)))
            sessions.append(s)
            heard[user] = []
            subs.append(s.declare_subscriber(f"pcm/{run}/**", lambda smp, u=user: heard[u].append(str(smp.key_expr))))
            subs.append(s.declare_subscriber(topics.observation(run, "agent2"),
                                             lambda smp, u=user: heard[u].append(str(smp.key_expr))))
        perception = zenoh.open(zenoh_config(connect=endpoint, **creds.client("perception")))
        world = zenoh.open(zenoh_config(connect=endpoint, **creds.client("world")))
        sessions += [perception, world]
        time.sleep(0.5)
        perception.put(topics.observation(run, "agent2"), b"private")
        world.put(topics.world_state(run), b"state")
        time.sleep(0.5)
        assert heard["agent1"] == [] and heard["estop"] == []  # neither asked for a key it may hear
        assert heard["view"] == []
        for s in subs:
            s.undeclare()
        subs.clear()
        v = sessions[1]
        subs.append(v.declare_subscriber(topics.world_state(run), lambda smp: heard["view"].append("state")))
        subs.append(v.declare_subscriber(topics.observation(run, "agent2"), lambda smp: heard["view"].append("obs")))
        time.sleep(0.3)
        perception.put(topics.observation(run, "agent2"), b"private")
        world.put(topics.world_state(run), b"state")
        time.sleep(0.5)
        assert heard["view"] == ["state"]  # a spectator sees the world, not an agent's observation
        for s in subs:
            s.undeclare()
    finally:
        for s in sessions:
            s.close()
        router.close()


# -- a whole run under the ACL, attacked -------------------------------------------------------

def rss_kib(pid: int) -> int | None:
    """The resident size of a live process, None once it has exited."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def pids_named(pattern: str) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if re.search(pattern, cmd):
                out.append(int(p.name))
    return out


def every_command_line() -> list[str]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                out.append((p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"))
            except OSError:
                pass
    return out


def test_a_real_run_under_the_acl_is_the_undisturbed_run_whatever_intruders_send(tmp_path):
    """`pcm run` (embedded router, authenticated by default): an anonymous client is refused; the
    spectator's and an agent's credentials, taken from the run's own files, cannot forge moves,
    observations, world states (tick 10**6) or statuses; a forged Status cannot zero the world's
    rejection count; oversized payloads are counted and dropped, 10 MB ones do not grow the world
    or the recorder by their size; no password is on any command line; the trajectory is the
    direct run's."""
    out = tmp_path / "run"
    run_id = "attacked"
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "run", "situation1", "--condition", "dp3",
                             "--seed", "0", "--run-id", run_id, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    end = time.monotonic() + 120
    while not any(line.startswith("# router ") for line in lines):
        assert time.monotonic() < end and proc.poll() is None, lines
        time.sleep(0.05)
    endpoint = re.search(r"# router (tcp/127\.0\.0\.1:\d+); watch live: .* --credentials (\S+)", "".join(lines))
    endpoint, view_file = endpoint.group(1), Path(endpoint.group(2))
    cred_dir = out / "credentials"
    assert view_file == cred_dir / "view"
    assert (cred_dir.stat().st_mode & 0o777) == 0o700
    assert all((f.stat().st_mode & 0o777) == 0o600 for f in cred_dir.iterdir())
    passwords = [line.split(":", 1)[1] for line in (cred_dir / "router.txt").read_text().splitlines()]
    assert len(passwords) == len(run_users(AGENTS)) and all(len(p) >= 20 for p in passwords)

    for kw in ({}, {"user": "agent1", "password": "guess"}):
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(connect=endpoint, **kw)).close()

    spectator = zenoh.open(zenoh_config(connect=endpoint, user="view", password=read_credentials(cred_dir / "view")[1]))
    agent1 = zenoh.open(zenoh_config(connect=endpoint, user="agent1", password=read_credentials(cred_dir / "agent1")[1]))
    seen_states = []
    watch = spectator.declare_subscriber(topics.world_state(run_id), lambda s: seen_states.append(1))
    while not seen_states:
        assert time.monotonic() < end and proc.poll() is None
        time.sleep(0.05)
    assert not [c for c in every_command_line() if any(pw in c for pw in passwords)]
    world_pid = pids_named(r"--service world\b.*--run-id attacked\b")
    recorder_pid = pids_named(r"--service recorder\b.*--run-id attacked\b")
    assert len(world_pid) == 1 and len(recorder_pid) == 1
    rss_before = {p: rss_kib(p) for p in world_pid + recorder_pid}

    w = {"run_id": run_id, "sender": "world"}
    forged_state = WorldState.make(**w, tick=10**6, poses={"agent1": (5.0, 5.0, 0.0), "agent2": (0, 0, 0),
                                                            "cube": (1.0, 1.0, 0.0)}).encode()
    forged_status = Status.make(**w, tick=70, service="world", state="done", rejected={}).encode()
    forged = [(topics.move(run_id, "agent2"), MoveMsg.make(run_id=run_id, tick=t, sender="agent2", agent="agent2",
                                                           move="forward").encode()) for t in range(71)]
    forged += [(topics.world_state(run_id), forged_state), (topics.status(run_id, "world"), forged_status),
               (topics.observation(run_id, "agent1"), Observation.make(
                   run_id=run_id, tick=5, sender="perception", agent="agent1", own_pose=(3.0, 3.0, 0.0),
                   sightings=[]).encode()),
               (topics.ESTOP, b"{}"), ("pcm/other/agent/agent1/move", b"another run")]
    own_status = topics.status(run_id, "agent1")  # agent1's own key, claiming to be the world's status
    big = b"x" * (10 * 1024 * 1024)
    oversize = b" " * (2 * limits.max_payload(topics.move(run_id, "agent1")))
    agent1_pubs = {k: agent1.declare_publisher(k) for k in
                   {k for k, _ in forged} | {own_status, topics.move(run_id, "agent1")}}
    spectator_pubs = {k: spectator.declare_publisher(k) for k, _ in forged}
    rounds = 0
    rss_5: dict[int, int] = {}
    rss_15 = dict(rss_before)  # each process's last reading up to round 15 (a fast run may end before)
    alive_rounds = dict.fromkeys(rss_before, 0)
    while proc.poll() is None:
        for key, payload in forged:
            agent1_pubs[key].put(payload)
            spectator_pubs[key].put(payload)
        agent1_pubs[own_status].put(forged_status)
        agent1_pubs[topics.move(run_id, "agent1")].put(oversize)
        if rounds < 15:
            agent1_pubs[topics.move(run_id, "agent1")].put(big)
        if rounds <= 15:
            for p in rss_before:
                r = rss_kib(p)
                if r is not None:
                    rss_15[p], alive_rounds[p] = r, rounds
                    if rounds == 5:
                        rss_5[p] = r
        rounds += 1
        time.sleep(0.02)
    assert proc.wait() == 0, "".join(lines)
    for p in rss_before:  # dropped before Python copies them: Zenoh's buffers grow once, then stay
        assert alive_rounds[p] >= 8, (p, alive_rounds)  # at least 8 payloads of 10 MB heard, 3 after round 5
        assert rss_15[p] - rss_before[p] < 60 * 1024, (p, rss_before, rss_15)
        assert rss_15[p] - rss_5[p] < 8 * 1024, (p, rss_5, rss_15)  # more 10 MB payloads: no growth
    for pub in [*agent1_pubs.values(), *spectator_pubs.values()]:
        pub.undeclare()
    watch.undeclare()
    spectator.close()
    agent1.close()

    assert not cred_dir.exists()  # the passwords died with the router
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"]
    assert summary["rejected_by_schema"]["world"].get("oversize", 0) >= 1  # not zeroed by the forged Status
    recorded = [(k, d) for k, _, _, d in read_messages(out / "run.mcap")]
    assert not any(b"forward" in d and "agent2/move" in k and json.loads(d)["sender"] != "agent2" for k, d in recorded)
    assert not any(k.endswith("/world/state") and json.loads(d)["tick"] == 10**6 for k, d in recorded)
    assert all(len(d) <= limits.max_payload(k) for k, d in recorded if topics.kind_of(k))  # bus keys (not Foxglove's)
    assert_same_trajectory(json.loads((out / "trajectory.json").read_text()), direct_trajectory("situation1", "dp3", 0))


def test_the_launcher_on_an_authenticated_router_hands_each_service_its_own_line(tmp_path):
    """`pcm run --connect` with a router dictionary: the launcher is 'launcher', every child
    authenticates as itself, the run is the direct run; a wrong password is one line, exit 2."""
    run_id = "shared"
    out = tmp_path / "cfg"
    assert subprocess.run([sys.executable, "-m", "services.runtime.security", "--run-id", run_id, "--agents", *AGENTS,
                           "--out", str(out)], cwd=ROOT, capture_output=True).returncode == 0
    cfg_json = json.loads((out / "router.json5").read_text())
    port = free_port()
    cfg = zenoh_config(listen=f"tcp/127.0.0.1:{port}", mode="router")
    cfg.insert_json5("transport", json.dumps(cfg_json["transport"]))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(out / "credentials.txt")))
    cfg.insert_json5("access_control", json.dumps(cfg_json["access_control"]))
    endpoint = f"tcp/127.0.0.1:{port}"
    with zenoh.open(cfg):
        wrong = tmp_path / "wrong"
        wrong.write_text("launcher:nope\n")
        wrong.chmod(0o600)
        bad = subprocess.run([sys.executable, "-m", "services.cli", "run", "situation1", "--connect", endpoint,
                              "--run-id", run_id, "--credentials", str(wrong), "--out", str(tmp_path / "bad")],
                             cwd=ROOT, capture_output=True, text=True)
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "refused" in bad.stderr, bad.stderr
        assert "Traceback" not in bad.stderr
        run = subprocess.run([sys.executable, "-m", "services.cli", "run", "situation1", "--condition", "dp1",
                              "--seed", "3", "--connect", endpoint, "--run-id", run_id, "--user", "launcher",
                              "--credentials", str(out / "credentials.txt"), "--out", str(tmp_path / "run")],
                             cwd=ROOT, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
    assert_same_trajectory(json.loads((tmp_path / "run" / "trajectory.json").read_text()),
                           direct_trajectory("situation1", "dp1", 3))


def test_credentials_files_must_be_private_and_never_on_the_command_line(tmp_path):
    f = tmp_path / "cred"
    f.write_text("agent1:secret\n")
    f.chmod(0o644)
    for argv in (["estop", "--connect", "tcp/127.0.0.1:9", "--credentials", str(f)],
                 ["view", "--connect", "tcp/127.0.0.1:9", "--credentials", str(f)],
                 ["run", "situation1", "--service", "agent", "--agent", "agent1", "--connect", "tcp/127.0.0.1:9",
                  "--credentials", str(f)]):
        r = subprocess.run([sys.executable, "-m", "services.cli", *argv], cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 2 and "chmod 600" in r.stderr and r.stderr.count("\n") == 1, (argv, r.stderr)
    r = subprocess.run([sys.executable, "-m", "services.cli", "estop", "--connect", "tcp/127.0.0.1:9",
                        "--password", "x"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "--password" in r.stderr  # there is no such option
    f.chmod(0o600)
    assert read_credentials(f) == ("agent1", "secret")


# -- consumers, without an ACL: the in-process bus ---------------------------------------------

def inproc_perception(iterations_from: str = "situation1"):
    spec = RunSpec(iterations_from, "dp1", 0, "r", Path("."))
    setup, initial, _ = resolve(spec)
    loop = asyncio.new_event_loop()
    asyncio.set_event_loop(loop)
    hub = Hub()
    perception = PerceptionService(InProcBus(hub, loop), "r", setup)
    peer = InProcBus(hub, loop)
    heard: list[Observation] = []
    peer.subscribe(topics.observation("r", "agent1"), lambda k, p: heard.append(Observation.decode(p)))
    task = loop.create_task(perception.run())
    loop.run_until_complete(asyncio.sleep(0.01))
    poses = {n: tuple(map(float, p)) for n, p in zip(setup.scene.names, initial)}

    def state(tick: int, sender: str = "world", run: str = "r", done: bool = False) -> bytes:
        return WorldState.make(run_id=run, tick=tick, sender=sender, poses=poses, done=done).encode()

    def send(key: str, payload: bytes) -> None:
        peer.publish(key, payload)
        loop.run_until_complete(asyncio.sleep(0.01))

    return perception, heard, state, send, setup, (loop, task)


def test_a_forged_far_future_world_state_cannot_wedge_perception():
    perception, heard, state, send, setup, (loop, task) = inproc_perception()
    ws = topics.world_state("r")
    send(ws, state(0))
    send(ws, state(10**6))  # beyond the run's last tick: rejected, nothing moves forward
    send(ws, state(setup.iterations + 1))
    send(ws, state(1))
    send(ws, state(0))  # older: rejected
    send(ws, state(2, sender="perception"))  # not the world
    send(ws, state(2, run="other"))
    send(ws, b" " * (limits.max_payload(ws) + 1))
    send(ws, state(2))
    assert [o.tick for o in heard] == [0, 1, 2]
    assert perception.rejected["pcm.WorldState"] == 5 and perception.rejected["oversize"] == 1
    send(ws, state(setup.iterations, done=True))
    loop.run_until_complete(task)
    loop.close()


def test_consumers_take_the_sender_from_the_key():
    """An observation must come from perception, a valence from the agent of its key, a move
    likewise, on any bus: a field the sender fills in is checked against the key it came on."""
    from services.agent.port import AgentPort
    from services.world.service import WorldService

    spec = RunSpec("situation1", "dp1", 0, "r", Path("."))
    setup, initial, _ = resolve(spec)
    loop = asyncio.new_event_loop()
    hub = Hub()
    heard = []

    class Port(AgentPort):
        def hear(self, agent, tick, valence):
            heard.append((agent, tick))

    port = Port(InProcBus(hub, loop), "r", setup, "agent1")
    world = WorldService(InProcBus(hub, loop), "r", setup, initial)
    port.declare()
    world.watch()
    world.tick = 3
    peer = InProcBus(hub, loop)
    common = {"run_id": "r", "tick": 3}
    obs = dict(common, agent="agent1", own_pose=(0.0, 0.0, 0.0), sightings=[])
    peer.publish(topics.observation("r", "agent1"), Observation.make(**obs, sender="world").encode())
    peer.publish(topics.observation("r", "agent1"), Observation.make(**obs, sender="perception").encode())
    peer.publish(topics.valence("r", "agent2"), ValenceMsg.make(**common, sender="agent1", agent="agent2",
                                                                valence=0.5).encode())
    peer.publish(topics.valence("r", "agent2"), ValenceMsg.make(**common, sender="agent2", agent="agent2",
                                                                valence=0.5).encode())
    peer.publish(topics.move("r", "agent2"), MoveMsg.make(**common, sender="agent1", agent="agent2",
                                                          move="stay").encode())
    peer.publish(topics.move("r", "agent2"), b"m" * 5000)
    peer.publish(topics.move("r", "agent2"), MoveMsg.make(**common, sender="agent2", agent="agent2",
                                                          move="stay").encode())
    loop.run_until_complete(asyncio.sleep(0.01))
    assert port.queue.qsize() == 1 and port.rejected["pcm.Observation"] == 1
    assert heard == [("agent2", 3)] and port.rejected["pcm.Valence"] == 1
    assert world.pending == {"agent2": "stay"} and world.rejected["pcm.Move"] == 1
    assert world.rejected["oversize"] == 1
    loop.close()


def test_an_oversized_payload_is_counted_without_being_copied_into_python():
    import tracemalloc

    port = free_port()
    router = zenoh.open(zenoh_config(listen=f"tcp/127.0.0.1:{port}", mode="router"))
    loop = asyncio.new_event_loop()
    bus = ZenohBus(zenoh_config(connect=f"tcp/127.0.0.1:{port}"), loop)
    sender = zenoh.open(zenoh_config(connect=f"tcp/127.0.0.1:{port}"))
    try:
        from services.runtime.base import Service

        svc = Service(bus, "r", "world")
        moves = []
        svc.on(topics.all_moves("r"), MoveMsg, lambda k, m: moves.append(m.tick))

        def move(tick: int) -> bytes:
            return MoveMsg.make(run_id="r", tick=tick, sender="agent1", agent="agent1", move="stay").encode()

        def until(predicate, send: bytes | None = None) -> None:
            end = time.monotonic() + 60
            while not predicate():
                assert time.monotonic() < end
                if send is not None:
                    sender.put(topics.move("r", "agent1"), send)
                loop.run_until_complete(asyncio.sleep(0.05))

        until(lambda: moves, send=move(0))  # the subscription has reached the router
        big = b"x" * (10 * 1024 * 1024)
        tracemalloc.start()
        # BLOCK: under the default congestion control (drop) a loaded router may drop the 10 MB
        # sample before the service ever sees it, and there would be nothing to count
        block = zenoh.CongestionControl.BLOCK
        sender.put(topics.move("r", "agent1"), big, congestion_control=block)
        sender.put(topics.move("r", "agent1"), move(1), congestion_control=block)
        until(lambda: 1 in moves)  # in order after the big one, from the same publisher
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert svc.rejected["oversize"] == 1 and set(moves) == {0, 1}  # counted, and the service goes on
        assert peak < 1024 * 1024, peak  # the 10 MB never became a Python object here
    finally:
        bus.close()
        sender.close()
        router.close()
        loop.close()


def test_compose_deployment_matches_the_launcher_and_keeps_secrets_off_command_lines():
    yaml = pytest.importorskip("yaml")
    compose = yaml.safe_load((ROOT / "compose" / "docker-compose.yml").read_text())
    services = compose["services"]
    from services.runtime.launcher import launched_services

    launched = {(agent or kind): kind for _, kind, agent in launched_services(AGENTS)}
    assert set(services) - {"router"} == set(launched)
    text = (ROOT / "compose" / "docker-compose.yml").read_text()
    assert "PASSWORD" not in text and "--password" not in text
    for name, kind in launched.items():
        cmd = services[name]["command"]
        assert cmd[cmd.index("--service") + 1] == kind and "--connect" in cmd
        assert cmd[cmd.index("--credentials") + 1] == f"/run/secrets/{name}"
        assert services[name]["secrets"] == [name]
        assert compose["secrets"][name]["file"] == f"./zenoh/credentials/{name}"
        if kind == "agent":
            assert cmd[cmd.index("--agent") + 1] == name
    run_arg = services["world"]["command"][services["world"]["command"].index("--run-id") + 1]
    run_id = re.fullmatch(r"\$\{RUN_ID:-([\w-]+)\}", run_arg).group(1)
    router = json.loads((ROOT / "compose" / "zenoh" / "router.json5").read_text())
    assert router == router_config(run_id, AGENTS)
    assert router["access_control"] == router_acl(run_id, AGENTS)
