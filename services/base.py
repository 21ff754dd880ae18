"""What every service shares: strict decoding with counted rejections, status, liveliness."""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections import Counter
from pathlib import Path
from typing import Callable

from pcm_lib import topics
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


class Service:
    """A named participant of one run on a bus."""

    def __init__(self, bus: Bus, run_id: str, name: str):
        self.bus = bus
        self.run_id = run_id
        self.name = topics.check_id(name)
        self.rejected: Counter[str] = Counter()
        self.log = logging.getLogger(f"pcm.{name}")

    def on(self, keyexpr: str, schema: type[Message], handler: Callable[[str, Message], None]) -> None:
        """Subscribe; a payload that is not a valid ``schema`` of this run is rejected and counted."""

        def receive(key: str, payload: bytes) -> None:
            try:
                msg = schema.decode(payload)
                if msg.run_id != self.run_id:
                    raise MessageError(f"{schema.SCHEMA}: run_id {msg.run_id!r} is not this run's")
                handler(key, msg)
            except MessageError as exc:
                self.rejected[schema.SCHEMA] += 1
                self.log.warning("rejected on %s: %s", key, exc)

        self.bus.subscribe(keyexpr, receive)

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
