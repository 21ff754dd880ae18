"""The bus seen by a service: publish, subscribe, liveliness — over Zenoh or in process.

Services are asyncio programs; callbacks are always delivered on the service's
event loop (Zenoh calls back from its own threads, so samples are handed over
with ``call_soon_threadsafe``).  ``InProcBus`` runs the very same services in
one process with no sockets, for fast batch runs and as the oracle of the
distributed run.

Every entry point opens its bus as a context manager, as the zenoh-python
examples open their session (``with zenoh.open(conf) as session:``)::

    with ZenohBus(zenoh_config(connect=endpoint, user=user, password=password)) as bus:
        ...

``open_router`` opens a router session (the embedded router of a run or of a
replay) the same way, and ``connection_args`` declares the options that say
which router to join and as whom, for every command that joins one.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
from dataclasses import dataclass, field
from typing import Callable

import zenoh

log = logging.getLogger("pcm.bus")

Callback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]
Limit = Callable[[str], int]  # a key's largest acceptable payload, in bytes
Oversize = Callable[[str, int], None]  # told the key and size of a payload dropped for its size


class BusError(RuntimeError):
    """A session that could not be opened (router unreachable, credentials refused): one line."""


def zenoh_config(connect: str | None = None, listen: str | None = None, mode: str = "client",
                 user: str | None = None, password: str | None = None) -> zenoh.Config:
    """A session configuration with multicast scouting off (loopback runs stay private)."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps([connect]))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps([listen]))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    return cfg


def open_session(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open``, with a refused or unreachable router as a one-line ``BusError``."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        why = (str(exc).splitlines() or [repr(exc)])[0].split("  at ")[0]  # without Zenoh's source location
        raise BusError(f"cannot open a Zenoh session (router unreachable, or user and password refused): "
                       f"{why}") from None


def open_router(config: zenoh.Config | int) -> zenoh.Session:
    """A Zenoh router session: ``config``, or an open router (no access control) on ``tcp/127.0.0.1:PORT``.

    A ``zenoh.Session``: close it, or use it as a context manager."""
    if isinstance(config, int):
        config = zenoh_config(listen=f"tcp/127.0.0.1:{config}", mode="router")
    return open_session(config)


def connection_args(parser: argparse.ArgumentParser, required: bool = False,
                    connect_help: str = "the Zenoh router to join, e.g. tcp/10.0.0.5:7447") -> None:
    """Declare ``--connect ENDPOINT``, ``--user`` and ``--credentials FILE`` on ``parser``: which router to
    join and as whom (``security.client_credentials`` reads them; a password never on the command line)."""
    parser.add_argument("--connect", required=required, metavar="ENDPOINT", help=connect_help)
    parser.add_argument("--user", help="Zenoh user name, for a router with authentication (password: "
                                       "--credentials or $PCM_PASSWORD)")
    parser.add_argument("--credentials", metavar="FILE", help="0600 file of user:password lines (never a "
                                                              "password on the command line)")


class Bus:
    """The interface every service uses; a context manager that closes the bus on exit."""

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def publish(self, key: str, payload: bytes) -> None:
        raise NotImplementedError

    def subscribe(self, keyexpr: str, callback: Callback, limit: Limit | None = None,
                  oversize: Oversize | None = None) -> None:
        """``callback(key, payload)`` for every sample; with ``limit``, a payload larger than
        ``limit(key)`` is dropped before it is copied and ``oversize(key, size)`` is called instead."""
        raise NotImplementedError

    def declare_alive(self, key: str) -> None:
        raise NotImplementedError

    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class ZenohBus(Bus):
    """A Zenoh session; every declared entity is undeclared on close (an open
    Python-callback subscriber at exit would hang the interpreter)."""

    def __init__(self, config: zenoh.Config, loop: asyncio.AbstractEventLoop | None = None):
        """``loop``: where callbacks run (default: the running loop when the first subscription is made;
        a bus that only publishes needs none)."""
        self._loop = loop
        self.session = open_session(config)
        self._entities: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = pub
        pub.put(payload)

    def _deliver(self, callback: Callback, key: str, payload: bytes) -> None:
        if not self._closed:
            callback(key, payload)

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        return self._loop

    def subscribe(self, keyexpr: str, callback: Callback, limit: Limit | None = None,
                  oversize: Oversize | None = None) -> None:
        loop = self.loop

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                size = len(sample.payload)
                if limit is not None and size > limit(key):  # dropped here, on Zenoh's thread: never copied
                    if oversize is not None:
                        loop.call_soon_threadsafe(self._deliver, oversize, key, size)
                    return
                loop.call_soon_threadsafe(self._deliver, callback, key, sample.payload.to_bytes())
            except RuntimeError:  # loop closed while shutting down
                pass

        self._entities.append(self.session.declare_subscriber(keyexpr, on_sample))

    def declare_alive(self, key: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> None:
        loop = self.loop

        def on_sample(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            try:
                loop.call_soon_threadsafe(self._deliver_alive, callback, str(sample.key_expr), alive)
            except RuntimeError:
                pass

        self._entities.append(self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=True))

    def _deliver_alive(self, callback: AliveCallback, key: str, alive: bool) -> None:
        if not self._closed:
            callback(key, alive)

    def alive_now(self, keyexpr: str, timeout_s: float = 2.0) -> list[str]:
        """The keys of the liveliness tokens matching ``keyexpr`` on the router now (a blocking query)."""
        replies = self.session.liveliness().get(keyexpr, timeout=timeout_s)
        return sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for ent in [*self._entities, *self._publishers.values()]:
            try:
                ent.undeclare()
            except Exception:  # already gone with the session
                pass
        self.session.close()


@dataclass
class Hub:
    """The in-process medium shared by every ``InProcBus`` of one run."""

    subscribers: list[tuple[zenoh.KeyExpr, Callback, asyncio.AbstractEventLoop, Limit | None, Oversize | None]] = \
        field(default_factory=list)
    alive: set[str] = field(default_factory=set)
    watchers: list[tuple[zenoh.KeyExpr, AliveCallback, asyncio.AbstractEventLoop]] = field(default_factory=list)
    taps: list[Callable[[str, bytes], None]] = field(default_factory=list)


class InProcBus(Bus):
    """Same semantics as ``ZenohBus``: deliveries are scheduled, never re-entrant."""

    def __init__(self, hub: Hub, loop: asyncio.AbstractEventLoop | None = None):
        self.hub = hub
        self.loop = loop or asyncio.get_event_loop()
        self._mine: list = []
        self._tokens: list[str] = []

    def publish(self, key: str, payload: bytes) -> None:
        ke = zenoh.KeyExpr(key)
        for tap in self.hub.taps:
            tap(key, payload)
        for sub_ke, cb, loop, limit, oversize in list(self.hub.subscribers):
            if sub_ke.intersects(ke):
                if limit is not None and len(payload) > limit(key):
                    if oversize is not None:
                        loop.call_soon(oversize, key, len(payload))
                else:
                    loop.call_soon(cb, key, payload)

    def subscribe(self, keyexpr: str, callback: Callback, limit: Limit | None = None,
                  oversize: Oversize | None = None) -> None:
        entry = (zenoh.KeyExpr(keyexpr), callback, self.loop, limit, oversize)
        self.hub.subscribers.append(entry)
        self._mine.append(("sub", entry))

    def declare_alive(self, key: str) -> None:
        self.hub.alive.add(key)
        self._tokens.append(key)
        self._notify(key, True)

    def _notify(self, key: str, alive: bool) -> None:
        ke = zenoh.KeyExpr(key)
        for w_ke, cb, loop in list(self.hub.watchers):
            if w_ke.intersects(ke):
                loop.call_soon(cb, key, alive)

    def watch_alive(self, keyexpr: str, callback: AliveCallback) -> None:
        entry = (zenoh.KeyExpr(keyexpr), callback, self.loop)
        self.hub.watchers.append(entry)
        self._mine.append(("watch", entry))
        for key in sorted(self.hub.alive):
            if entry[0].intersects(zenoh.KeyExpr(key)):
                self.loop.call_soon(callback, key, True)

    def close(self) -> None:
        for kind, entry in self._mine:
            (self.hub.subscribers if kind == "sub" else self.hub.watchers).remove(entry)
        self._mine.clear()
        for key in self._tokens:
            self.hub.alive.discard(key)
            self._notify(key, False)
        self._tokens.clear()
