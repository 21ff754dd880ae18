"""The launcher's child processes, supervised: started, followed by their liveliness tokens,
restarted when they crash and can come back, and stopped at the end.

A crashed agent, person's page, perception, recorder or gateway is restarted
(each resumes from its checkpoint) up to ``max_restarts`` times; a process that
cannot come back (no restart left, not restartable, or it died before joining)
fails the run at once with one line (``failure``).  Every time a service is
without its token, or its process is down, is an outage (``spans``: with the
ticks it spanned).
"""

from __future__ import annotations

import asyncio
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

from pcm_lib import topics

from .procs import reap, spawn

RESTARTABLE = ("agent:", "human:", "gateway:", "perception", "recorder")


@dataclass
class Proc:
    name: str
    argv: list[str]
    process: asyncio.subprocess.Process | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)
    pids: list[int] = field(default_factory=list)
    joined: bool = False  # its liveliness token appeared since its latest start
    token: str | None = None  # the name of its liveliness token


def exit_reason(rc: int) -> str:
    return f"killed by signal {-rc}" if rc < 0 else f"exited with {rc}"


def token_name(proc_name: str) -> str | None:
    """The liveliness token a launched process announces (None: a simulated robot has none)."""
    kind, _, who = proc_name.partition(":")
    if kind in ("agent", "human"):
        return who
    if kind == "gateway":
        return topics.gateway(who)
    return None if kind == "robot" else kind


class Supervisor:
    """The processes of one run, by name (``procs``), and what became of them."""

    def __init__(self, max_restarts: int = 3, tick_of: Callable[[float], int] = lambda t: -1):
        """``tick_of``: the tick being played at a ``time.monotonic()`` instant (-1: before tick 0)."""
        self.max_restarts = max_restarts
        self.tick_of = tick_of
        self.procs: dict[str, Proc] = {}
        self.alive: set[str] = set()  # the tokens present now
        self.outages: list[dict] = []  # {"service", "start", "end", "why"}: a service without its token
        self.failure: str | None = None  # the one line saying which process could not come back
        self.world_done = False
        self.finishing = False  # the world's final state was heard: services now end on their own
        self.stopping = False  # the launcher was told to stop (Ctrl-C, SIGTERM): exits now are the stop's

    async def launch(self, name: str, argv: list[str]) -> Proc:
        """Start the new process ``name``."""
        self.procs[name] = Proc(name, argv)
        await self.start(self.procs[name])
        return self.procs[name]

    async def start(self, p: Proc) -> None:
        p.token = token_name(p.name)
        p.joined = p.token is None
        # a gateway dies of SIGTERM with the launcher, on which it stops its robot's wheels before it exits
        p.process = await spawn(p.argv, signal.SIGTERM if p.name.startswith("gateway:") else signal.SIGKILL)
        p.pids.append(p.process.pid)

    def on_alive(self, key: str, up: bool) -> None:
        """A liveliness token came (``up``) or went: the outage it ends or begins."""
        name = key.rsplit("/", 1)[-1]
        (self.alive.add if up else self.alive.discard)(name)
        if name == "world":
            return  # the clock: its exit code says how it ended
        now = time.monotonic()
        open_ = [o for o in self.outages if o["service"] == name and o["end"] is None]
        if up:
            for o in open_:
                o["end"] = now
                print(f"# {name} is back at tick {self.tick_of(now)}", file=sys.stderr, flush=True)
            for p in self.procs.values():
                if p.token == name:
                    p.joined = True
        elif not open_ and not self.ending():
            self.outages.append({"service": name, "start": now, "end": None, "why": "liveliness token lost"})
            print(f"# {name} is down (no liveliness token) at tick {self.tick_of(now)}", file=sys.stderr, flush=True)

    def ending(self) -> bool:
        """The run is over or failed: tokens going away now are no outage."""
        return self.finishing or self.stopping or self.world_done or self.failure is not None

    def _note_exit(self, p: Proc, rc: int, restarting: bool) -> None:
        why = exit_reason(rc) + (f", restarted ({p.restarts}/{self.max_restarts})" if restarting else "")
        for o in self.outages:
            if o["service"] == p.token and o["end"] is None:
                o["why"] = why if o["why"] == "liveliness token lost" else f"{o['why']}; then {why}"
                return
        if p.token is not None and not self.ending():
            self.outages.append({"service": p.token, "start": time.monotonic(), "end": None, "why": why})

    def fail(self, line: str) -> None:
        """The run fails: the first such line is the run's ``failure``, printed once."""
        if self.failure is None:
            self.failure = line
            print(f"error: {line}", file=sys.stderr, flush=True)

    def _cannot_restart(self, p: Proc) -> str | None:
        """Why ``p``, which just exited, is not restarted, as the end of the failure's line (None: it is)."""
        if not p.name.startswith(RESTARTABLE):
            return "; it is not restarted"
        if not p.joined:
            return " before joining the run; not restarted"
        if p.restarts >= self.max_restarts:
            return f" with no restart left ({p.restarts} of {self.max_restarts} used)"
        return None

    async def check(self) -> int | None:
        """Restart what crashed and can come back, fail the run on what cannot; the world's exit code once it ended."""
        for p in list(self.procs.values()):
            if p.process is None or p.process.returncode is None or len(p.exits) == len(p.pids):
                continue
            rc = p.process.returncode
            p.exits.append(rc)
            if p.name == "world":
                self.world_done = True
                if rc != 0:
                    self.fail(f"world {exit_reason(rc)}: the run cannot go on without its clock")
                return rc
            if self.finishing or self.stopping or self.failure is not None:
                continue
            why = self._cannot_restart(p)
            if why is not None:
                self._note_exit(p, rc, False)
                self.fail(f"{p.name} {exit_reason(rc)}{why}")
                continue
            p.restarts += 1
            self._note_exit(p, rc, True)
            print(f"# {p.name} {exit_reason(rc)}; restarting ({p.restarts}/{self.max_restarts})",
                  file=sys.stderr, flush=True)
            await self.start(p)
        return None

    async def wait_alive(self, names: set[str], timeout: float) -> bool:
        """Until every token of ``names`` is present (True), or the run fails or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while not names <= self.alive:
            await self.check()
            if self.failure is not None or self.stopping:
                return False
            if time.monotonic() > end:
                self.fail(f"{', '.join(sorted(names - self.alive))} not up after {timeout:.0f} s")
                return False
            await asyncio.sleep(0.02)
        return True

    async def supervise(self, stop: asyncio.Event) -> int | None:
        """Until the world finishes: restart what crashed; return the world's exit code (None: stopped)."""
        while not stop.is_set():
            rc = await self.check()
            if rc is not None:
                return rc
            if self.failure is not None:
                return None
            try:
                await asyncio.wait_for(stop.wait(), 0.05)
            except asyncio.TimeoutError:
                pass
        return None

    async def shutdown(self, abort: bool) -> None:
        """Let services finish (they see the world's 'done'), then stop the rest; the recorder last.
        ``abort`` (the run was stopped or failed): no grace."""
        self.world_done = True
        abort = abort or self.failure is not None
        others = [p for n, p in self.procs.items() if n != "recorder" and not n.startswith("robot:")]
        await self.reap(others, grace=5.0 if not abort else 0.0)
        # simulated robots last: their gateways have stopped them and let go
        await self.reap([p for n, p in self.procs.items() if n.startswith("robot:")], grace=0.0)
        rec = self.procs.get("recorder")
        if rec is not None:
            await asyncio.sleep(0.2 if not abort else 0.0)  # the last messages reach it
            await self.reap([rec], grace=0.0)

    async def reap(self, procs: list[Proc], grace: float) -> None:
        """Give ``procs`` ``grace`` s in all to end on their own, then stop each (procs.reap)."""
        end = time.monotonic() + grace
        for p in procs:
            if p.process is None:
                continue
            await reap(p.process, max(0.0, end - time.monotonic()))
            if len(p.exits) < len(p.pids):
                p.exits.append(p.process.returncode)

    def spans(self) -> list[dict]:
        """The outages, each with the ticks it spanned."""
        end = time.monotonic()
        return [{"service": o["service"], "why": o["why"], "from_tick": self.tick_of(o["start"]),
                 "to_tick": self.tick_of(o["end"] if o["end"] is not None else end),
                 "seconds": round((o["end"] if o["end"] is not None else end) - o["start"], 3),
                 "came_back": o["end"] is not None} for o in self.outages]

    def processes(self) -> dict:
        """summary.json's processes: per name, its pids, exit codes and restarts."""
        return {n: {"pids": p.pids, "exit_codes": p.exits, "restarts": p.restarts} for n, p in self.procs.items()}
