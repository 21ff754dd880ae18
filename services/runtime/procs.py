"""Child processes and loopback ports, for whatever starts processes (the launcher, ``pcm replay``).

``spawn`` starts a child that dies with the thread that started it (Linux
parent-death signal, ``parent_death_hook``); ``reap`` lets a child end on its
own for a grace period, then sends SIGTERM, then SIGKILL.  ``free_port`` and
``free_udp_port`` name a loopback port that was free a moment ago.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import signal
import socket

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def parent_death_hook(signum: int = signal.SIGKILL):
    """A ``preexec_fn`` making the child receive ``signum`` when the thread that forked it ends, and
    start with SIGINT ignored.

    Linux ties the parent-death signal to the forking thread, so children are
    started from the event loop's (main) thread.  If the parent is already gone
    when the child runs the hook, the child exits at once.  A Ctrl-C at the
    terminal reaches the whole process group; the parent stops its children
    itself, so a child still importing must not die of it with a traceback
    (Python keeps an inherited SIG_IGN; a service's own handler, installed once
    it runs, replaces it).  Off Linux the hook only ignores SIGINT.
    """
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the forked child
    except (OSError, AttributeError):
        prctl = None
    parent = os.getpid()

    def hook() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if prctl is not None:
            prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
            if os.getppid() != parent:
                os._exit(1)

    return hook


async def spawn(argv: list[str], death_signal: int = signal.SIGKILL) -> asyncio.subprocess.Process:
    """Start ``argv`` (unbuffered output); it receives ``death_signal`` when this thread ends.

    SIGKILL ends a child at once whatever it is doing (even stopped); a child
    with something to let go of first (a gateway stops its robot's wheels) is
    given SIGTERM instead.  Call it from the event loop's thread.
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return await asyncio.create_subprocess_exec(*argv, env=env, preexec_fn=parent_death_hook(death_signal))


async def reap(process: asyncio.subprocess.Process, grace_s: float = 0.0, term_timeout_s: float = 5.0) -> int:
    """Wait up to ``grace_s`` for ``process`` to end on its own, then SIGTERM it, and after
    ``term_timeout_s`` more SIGKILL it; its return code."""
    if process.returncode is None and grace_s > 0:
        try:
            await asyncio.wait_for(process.wait(), grace_s)
        except asyncio.TimeoutError:
            pass
    if process.returncode is None:
        process.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(process.wait(), term_timeout_s)
        except asyncio.TimeoutError:
            process.kill()
            await process.wait()
    return process.returncode


def free_port() -> int:
    """A TCP port of 127.0.0.1 that was free when asked."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 that was free when asked."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
