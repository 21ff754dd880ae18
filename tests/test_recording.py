"""Recordings: read by the standard MCAP reader, bounded loss when killed, continuations, a full disk.

Real processes over a real Zenoh session on loopback; a real ENOSPC on a small
tmpfs (skipped, with the reason, where mounting is not permitted).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from pcm_lib import topics
from pcm_lib.messages import Status
from services.agent.service import write_atomic
from services.runtime.bus import ZenohBus, open_router, zenoh_config
from services.runtime.inproc import run_inproc
from services.runtime.launcher import Launcher
from services.runtime.procs import free_port
from services.runtime.node import RunSpec
from services.runtime.recorder import CHUNK_BYTES, McapLog, read_messages, recording_files, recording_info

ROOT = Path(__file__).parent.parent
sys.path.insert(0, str(Path(__file__).parent))
from test_bus import short_scenario  # noqa: E402


class Stream:
    """A file seen through a pipe: the standard reader takes its non-seeking path."""

    def __init__(self, data: bytes):
        self._f = io.BytesIO(data)

    def read(self, n: int = -1) -> bytes:
        return self._f.read(n)

    def seekable(self) -> bool:
        return False


def standard_messages(path: Path, seekable: bool = True) -> list[tuple[str, bytes]]:
    """(topic, payload) of every message, as mcap.reader gives them; raises on anything it cannot read."""
    data = Path(path).read_bytes()
    reader = make_reader(io.BytesIO(data) if seekable else Stream(data))
    return [(c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]


def record_bytes(payload: bytes) -> int:
    """An MCAP message record: opcode, length, channel, sequence, two times, then the payload."""
    return 1 + 8 + 2 + 4 + 8 + 8 + len(payload)


async def wait_for(predicate, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        await asyncio.sleep(0.02)


# --- a finished run ---------------------------------------------------------------------------------


def test_a_finished_zenoh_run_opens_with_the_standard_reader(tmp_path):
    scenario = short_scenario(tmp_path, "situation1", 8)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", scenario, "--condition", "dp1", "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    with open(out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        msgs = [(c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    assert len(msgs) == summary.statistics.message_count
    assert [(t, d) for t, _, _, d in read_messages(out / "run.mcap")] == msgs
    ticks = [json.loads(d)["tick"] for t, d in msgs if t.endswith("/world/state")]
    assert ticks == list(range(9))
    rec = json.loads((out / "summary.json").read_text())["recordings"]
    assert rec == [{"file": "run.mcap", "bytes": (out / "run.mcap").stat().st_size, "messages": len(msgs),
                    "summary": True, "torn_tail": False}]


def test_an_inproc_run_opens_with_the_standard_reader(tmp_path):
    scenario = short_scenario(tmp_path, "situation3", 6)
    spec = RunSpec(scenario, "def", 1, "inproc1", tmp_path / "run")
    for _ in range(2):  # a second run on the same directory records from nothing
        rc, rows = asyncio.run(run_inproc(spec, quiet=True))
        assert rc == 0
    assert recording_files(spec.out) == [spec.out / "run.mcap"]
    with open(spec.out / "run.mcap", "rb") as f:
        reader = make_reader(f)
        n = reader.get_summary().statistics.message_count
        states = [json.loads(m.data)["tick"] for _, c, m in reader.iter_messages() if c.topic.endswith("/world/state")]
    assert states == list(range(7)) and n > len(states)
    assert json.loads((spec.out / "summary.json").read_text())["recordings"][0]["messages"] == n


# --- what a kill costs --------------------------------------------------------------------------------


def test_at_every_instant_the_file_is_readable_and_misses_at_most_the_open_chunk(tmp_path):
    """The file as a SIGKILL would leave it after any write: the standard reader (both paths)
    reads a prefix of the messages, and what is missing is at most CHUNK_BYTES of records."""
    log = McapLog(tmp_path / "run.mcap", flush_s=3600)
    sent: list[bytes] = []
    worst = 0
    for i in range(400):
        payload = b"%05d" % i + b"x" * (37 * (i % 11) + (3000 if i % 97 == 5 else 0))
        log.write(topics.status("r", "probe"), payload)
        sent.append(payload)
        for seekable in (True, False):
            got = [d for _, d in standard_messages(log.path, seekable)]
            assert got == sent[: len(got)]
        assert len(got) == log.flushed
        missing = sum(record_bytes(p) for p in sent[len(got):])
        assert missing <= CHUNK_BYTES
        worst = max(worst, missing)
    assert worst > CHUNK_BYTES // 2  # the bound was approached, not trivially met
    log.flush_s = 0.0
    log.tick()  # the open chunk is due: written without another message
    assert [d for _, d in standard_messages(log.path)] == sent
    log.close()
    with open(log.path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == len(sent)


def recorder_argv(out: Path, endpoint: str, run_id: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", "run", "situation1", "--service", "recorder", "--run-id", run_id,
            "--out", str(out), "--connect", endpoint]


class Probe:
    """The test's side of the bus: the recorder's liveliness and Status, and numbered messages."""

    def __init__(self, endpoint: str, run_id: str):
        self.run_id = run_id
        self.bus = ZenohBus(zenoh_config(connect=endpoint), asyncio.get_running_loop())
        self.alive: set[str] = set()
        self.statuses: list[Status] = []
        self.sent: list[bytes] = []
        self.bus.watch_alive(topics.all_alive(run_id),
                             lambda k, up: (self.alive.add if up else self.alive.discard)(k.rsplit("/", 1)[-1]))
        self.bus.subscribe(topics.status(run_id, "recorder"), lambda k, p: self.statuses.append(Status.decode(p)))

    def send(self) -> None:
        msg = Status.make(run_id=self.run_id, tick=len(self.sent), sender="probe", service="probe", state="ok",
                          detail="x" * 40)
        self.sent.append(msg.encode())
        self.bus.publish(topics.status(self.run_id, "probe"), self.sent[-1])


def test_a_sigkilled_recorder_process_loses_at_most_the_open_chunk(tmp_path):
    run_id, port = "kill1", free_port()
    router = open_router(port)
    out = tmp_path / "run"

    async def go():
        probe = Probe(f"tcp/127.0.0.1:{port}", run_id)
        proc = subprocess.Popen(recorder_argv(out, f"tcp/127.0.0.1:{port}", run_id), cwd=ROOT)
        try:
            await wait_for(lambda: "recorder" in probe.alive, 60)
            # stream until the recorder has written its third chunk, then kill it as soon as it says so
            while sum(st.state == "recording" for st in probe.statuses) < 4:
                probe.send()
                await asyncio.sleep(0.005)  # slow enough that what is in flight at the kill is well under a chunk
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            return probe, proc.returncode
        finally:
            probe.bus.close()

    try:
        probe, rc = asyncio.run(go())
    finally:
        router.close()
    assert rc == -signal.SIGKILL
    main = out / "run.mcap"
    for seekable in (True, False):  # the standard reader, indexed (it falls back: no summary) and streamed
        got = [d for t, d in standard_messages(main, seekable) if t.endswith("/status/probe")]
        assert got == probe.sent[: len(got)]  # a prefix: nothing out of order, nothing corrupt
    last = probe.statuses[-1]
    on_disk = int(last.detail.split(": ")[1].split()[0])
    assert len(standard_messages(main)) >= on_disk  # everything it reported written is there
    lost = sum(record_bytes(p) for p in probe.sent[len(got):])
    assert lost <= CHUNK_BYTES
    assert [(t, d) for t, _, _, d in read_messages(main)] == standard_messages(main)
    info = recording_info(main)
    assert not info["summary"] and not info["torn_tail"] and info["messages"] == len(standard_messages(main))


# --- a restarted recorder -----------------------------------------------------------------------------


def probe_messages(path: Path) -> list[bytes]:
    return [d for t, _, _, d in read_messages(path) if t.endswith("/status/probe")] if path.exists() else []


def test_a_restarted_recorder_continues_into_a_new_file_and_readers_take_the_set(tmp_path):
    run_id, port = "cont1", free_port()
    router = open_router(port)
    out = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{port}"

    async def go():
        probe = Probe(endpoint, run_id)
        try:
            files = []
            for life, stop in enumerate((signal.SIGKILL, signal.SIGTERM, signal.SIGTERM)):
                name = ("run.mcap", "run.1.mcap", "run.2.mcap")[life]
                before = len(probe.sent)
                proc = subprocess.Popen(recorder_argv(out, endpoint, run_id), cwd=ROOT)
                await wait_for(lambda: any(st.state == "recording" and st.detail.startswith(name + ":")
                                           for st in probe.statuses), 60)
                for _ in range(60):
                    probe.send()
                    await asyncio.sleep(0.002)
                # everything sent is on disk (at most FLUSH_S later), then the recorder stops
                await wait_for(lambda: probe_messages(out / name) == probe.sent[before:], 30)
                snapshot = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in recording_files(out)}
                proc.send_signal(stop)
                assert proc.wait(30) == (-signal.SIGKILL if stop == signal.SIGKILL else 0)
                files.append((snapshot, [f.name for f in recording_files(out)]))
            return probe, files
        finally:
            probe.bus.close()

    try:
        probe, files = asyncio.run(go())
    finally:
        router.close()
    assert [names for _, names in files] == [["run.mcap"], ["run.mcap", "run.1.mcap"],
                                             ["run.mcap", "run.1.mcap", "run.2.mcap"]]
    final = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in recording_files(out)}
    assert final["run.mcap"] == files[0][0]["run.mcap"]  # the killed recorder's file is never touched again
    got = [d for t, _, _, d in read_messages(out / "run.mcap") if t.endswith("/status/probe")]
    assert got == probe.sent  # the three files, in order, hold every message sent
    assert [d for t, _, _, d in read_messages(out) if t.endswith("/status/probe")] == got  # the directory too
    infos = [recording_info(f) for f in recording_files(out)]
    assert [i["summary"] for i in infos] == [False, True, True]
    assert sum(i["messages"] for i in infos) == len(list(read_messages(out / "run.mcap")))


def test_a_run_whose_recorder_is_restarted_lists_both_files_and_inspect_reads_them(tmp_path):
    scenario = short_scenario(tmp_path, "situation1", 50)  # 7.5 s: time for a new recorder process to start
    spec = RunSpec(scenario, "dp1", 3, "restart1", tmp_path / "run", clock="realtime", period_s=0.15)

    async def go():
        launcher = Launcher(spec, quiet=True)
        task = asyncio.ensure_future(launcher.run())
        ckpt = spec.out / "checkpoints" / "agent1.json"
        await wait_for(lambda: ckpt.exists() and json.loads(ckpt.read_text())["mind"]["tick"] >= 5, 120)
        launcher.supervisor.procs["recorder"].process.send_signal(signal.SIGKILL)  # the launcher restarts it
        return await task

    asyncio.run(go())
    summary = json.loads((spec.out / "summary.json").read_text())
    assert summary["processes"]["recorder"]["restarts"] == 1
    assert [r["file"] for r in summary["recordings"]] == ["run.mcap", "run.1.mcap"]
    assert [r["summary"] for r in summary["recordings"]] == [False, True]
    for r in summary["recordings"]:
        assert r["messages"] == len(standard_messages(spec.out / r["file"])) > 0
    ticks = [json.loads(d)["tick"] for _, sch, _, d in read_messages(spec.out / "run.mcap") if sch == "pcm.WorldState"]
    assert ticks == sorted(ticks) and ticks[0] == 0 and ticks[-1] == 50  # both files, in order, to the end
    r = subprocess.run([sys.executable, "-m", "services.cli", "inspect", str(spec.out / "run.mcap")],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    rows = [int(line.split()[0]) for line in r.stdout.splitlines() if line.split()[0].isdigit()]
    by_dir = subprocess.run([sys.executable, "-m", "services.cli", "inspect", str(spec.out)],
                            capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert by_dir.returncode == 0 and by_dir.stdout == r.stdout  # the run directory names the same set
    assert rows == sorted(rows) and rows[0] == 0 and rows[-1] == 49 and {t for t in ticks if t < 50} <= set(rows)


# --- a full disk --------------------------------------------------------------------------------------


@contextlib.contextmanager
def tiny_disk(where: Path, size: str):
    """A tmpfs of ``size`` mounted at ``where`` (a real ENOSPC when it fills); skip if mounting is refused."""
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs to fill ({r.stderr.strip() or 'mount failed'}): needs root in a "
                    "namespace that permits mounts")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def fill(path: Path) -> None:
    """Append to ``path`` until the disk is full."""
    with open(path, "ab", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as exc:
            assert exc.errno == 28  # ENOSPC
    with contextlib.suppress(OSError), open(path, "ab", buffering=0) as f:  # the last bytes of a partial page
        while f.write(b"\0"):
            pass


def test_atomic_summary_writes_keep_the_old_file_on_a_full_disk(tmp_path):
    with tiny_disk(tmp_path / "disk", "64k") as disk:
        target = disk / "summary.json"
        write_atomic(target, json.dumps({"completed": False}))
        fill(disk / "filler")
        with pytest.raises(OSError):
            write_atomic(target, json.dumps({"completed": True, "pad": "x" * 100_000}))
        assert json.loads(target.read_text()) == {"completed": False}
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "summary.json"]


def test_a_disk_that_fills_mid_run_fails_the_run_and_keeps_the_recording_to_the_failure(tmp_path, capfd):
    with tiny_disk(tmp_path / "disk", "8m") as disk:
        scenario = short_scenario(tmp_path, "situation1", 70)  # 7 s: the disk is full, then has room again
        spec = RunSpec(scenario, "dp1", 4, "full1", disk / "run", clock="realtime", period_s=0.1)

        async def go():
            launcher = Launcher(spec, quiet=True)
            task = asyncio.ensure_future(launcher.run())
            mcap = spec.out / "run.mcap"
            await wait_for(lambda: mcap.exists() and mcap.stat().st_size > 2 * CHUNK_BYTES, 120)
            rec = launcher.supervisor.procs["recorder"].process
            rec.send_signal(signal.SIGSTOP)  # the disk stays full until the recorder meets it: nothing frees room
            fill(disk / "filler")
            ckpt = spec.out / "checkpoints" / "agent1.json"
            await asyncio.sleep(0.2)  # a write under way when the disk filled has ended
            tick = json.loads(ckpt.read_text())["mind"]["tick"]
            await asyncio.sleep(1.0)  # ten ticks of the real-time clock with no room for a checkpoint
            assert json.loads(ckpt.read_text())["mind"]["tick"] == tick  # the last checkpoint written is kept
            rec.send_signal(signal.SIGCONT)
            await wait_for(lambda: rec.returncode is not None, 60)
            (disk / "filler").unlink()  # room again, before the restarted recorder (a second away) looks
            return await task, launcher.recording_errors

        rc, errors = asyncio.run(go())
        err = capfd.readouterr().err
        assert rc == 1
        summary = json.loads((spec.out / "summary.json").read_text())
        assert not summary["completed"]
        assert summary["processes"]["recorder"]["exit_codes"][0] == 1
        assert errors and "No space left on device" in errors[0] and summary["recording_errors"] == errors
        assert "error: recording failed:" in err and "No space left on device" in err
        for a in ("agent1", "agent2"):  # each agent said so once, and again when it could write:
            said = [line for line in err.splitlines() if f"checkpoint {spec.out}/checkpoints/{a}.json" in line]
            assert ["not written" in line for line in said] == [True, False], said
            assert "No space left on device" in said[0] and "written again" in said[1]
        for a in ("agent:agent1", "agent:agent2"):
            assert summary["processes"][a]["exit_codes"] == [0] and summary["processes"][a]["restarts"] == 0
        assert summary["ticks_completed"] == 70
        msgs = standard_messages(spec.out / "run.mcap")  # readable to the failure, by the standard reader
        ticks = [json.loads(d)["tick"] for t, d in msgs if t.endswith("/world/state")]
        assert ticks and ticks == list(range(len(ticks))) and ticks[-1] < 70
        assert summary["recordings"][0] == recording_info(spec.out / "run.mcap")
        assert summary["recordings"][0]["messages"] == len(msgs) and not summary["recordings"][0]["summary"]
