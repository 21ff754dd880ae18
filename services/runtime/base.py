"""What every service shares: one lifecycle, strict decoding with counted rejections, status, liveliness.

Every service has the same lifecycle: ``await service.run()`` plays its part
and returns the process's exit code; ``service.close()`` lets go of what it
holds (a file, a robot), and may be called whether ``run`` finished, failed or
was stopped.  To stop a service, cancel the task running ``run``
(``node.serve`` does so on SIGTERM): a service whose stop is its normal end
(the recorder) returns its exit code then; any other ends with the
cancellation, which ``serve`` reports as ``STOPPED``.

A subscription (``Service.on``) rejects and counts, before its handler sees it:
a payload above its topic's size limit (``pcm_lib.limits``, dropped before it is
decoded or even copied), a payload that is not a valid message of the schema, a
message of another run, and a message whose ``sender`` is not the one the key
belongs to (``topics.senders_of``: only agent1 publishes ``agent/agent1/...``,
only the world the world state, only a service its status).  Under the router's
access control the key proves who published it, so a sender field that
disagrees with the key is a forgery; on an open bus the same check stops honest
mistakes and naive impostors.  ``forward=True`` also rejects a tick older than
the newest accepted on that key, and any tick above ``max_tick``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections import Counter
from pathlib import Path
from typing import Callable

from pcm_lib import limits, topics
from pcm_lib.messages import Message, MessageError, Status

from .bus import Bus


async def wait_until(predicate: Callable[[], bool], event: asyncio.Event, timeout: float) -> bool:
    """Until ``predicate()`` holds, re-checked each time ``event`` is set; False after ``timeout`` s."""
    end = time.monotonic() + timeout
    while not predicate():
        left = end - time.monotonic()
        if left <= 0:
            return False
        event.clear()
        try:
            await asyncio.wait_for(event.wait(), left)
        except asyncio.TimeoutError:
            return predicate()
    return True


def write_atomic(path: Path, text: str) -> None:
    """``path`` holds ``text`` whole, or keeps what it held (a temp file, fsync, then os.replace)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise


STOPPED = 143  # the exit code of a service stopped before it finished (128 + SIGTERM)


class Service:
    """A named participant of one run on a bus."""

    def __init__(self, bus: Bus, run_id: str, name: str):
        self.bus = bus
        self.run_id = run_id
        self.name = topics.check_id(name)
        self.rejected: Counter[str] = Counter()
        self.log = logging.getLogger(f"pcm.{name}")

    async def run(self) -> int:
        """Play the service's part until it is over; the exit code (0: it did its part)."""
        raise NotImplementedError

    def close(self) -> None:
        """Let go of what the service holds; idempotent (nothing, unless a service holds something)."""

    def on(self, keyexpr: str, schema: type[Message], handler: Callable[[str, Message], None],
           forward: bool = False, max_tick: int | None = None) -> None:
        """Subscribe; a payload that is too large, not a valid ``schema`` of this run, or not sent
        by the key's own publisher is rejected and counted.  ``forward``: ticks never go back
        (a repeat of the newest tick is let through) and never exceed ``max_tick``."""
        newest: dict[str, int] = {}

        def receive(key: str, payload: bytes) -> None:
            try:
                msg = schema.decode(payload)
                if msg.run_id != self.run_id:
                    raise MessageError(f"{schema.SCHEMA}: run_id {msg.run_id!r} is not this run's")
                senders = topics.senders_of(key)
                if msg.sender not in senders:
                    raise MessageError(f"{schema.SCHEMA}: sender {msg.sender!r} on {key}, which only "
                                       f"{' or '.join(senders) or 'nobody'} publishes")
                if forward:
                    if max_tick is not None and msg.tick > max_tick:
                        raise MessageError(f"{schema.SCHEMA}: tick {msg.tick} is past the run's last ({max_tick})")
                    if msg.tick < newest.get(key, -1):
                        raise MessageError(f"{schema.SCHEMA}: tick {msg.tick} is older than {newest[key]}")
                before = sum(self.rejected.values())
                handler(key, msg)
                if forward and sum(self.rejected.values()) == before:  # only what the handler took counts
                    newest[key] = max(msg.tick, newest.get(key, -1))
            except MessageError as exc:
                self.rejected[schema.SCHEMA] += 1
                self.log.warning("rejected on %s: %s", key, exc)

        self.bus.subscribe(keyexpr, receive, limits.max_payload, self._oversize)

    def subscribe_raw(self, keyexpr: str, callback: Callable[[str, bytes], None]) -> None:
        """Subscribe to undecoded payloads, with the topics' size limits (a recorder)."""
        self.bus.subscribe(keyexpr, callback, limits.max_payload, self._oversize)

    def _oversize(self, key: str, size: int) -> None:
        self.reject("oversize", f"{size} bytes on {key} (limit {limits.max_payload(key)})")

    def reject(self, schema: str, why: str) -> None:
        """Count a message that decoded but cannot be used (out of range, wrong sender)."""
        self.rejected[schema] += 1
        self.log.warning("rejected %s: %s", schema, why)

    def publish(self, key: str, msg: Message) -> None:
        self.bus.publish(key, msg.encode())

    def announce(self) -> None:
        self.bus.declare_alive(topics.alive(self.run_id, self.name))

    def status(self, state: str, tick: int = -1, detail: str = "") -> Status:
        st = Status.make(run_id=self.run_id, tick=tick, sender=self.name, service=self.name, state=state,
                         rejected=dict(self.rejected), detail=detail)
        self.publish(topics.status(self.run_id, self.name), st)
        return st
