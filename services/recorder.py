"""The recorder: every message of a run into one MCAP file, and the tools to read it back.

Each key expression is an MCAP channel; each of our message schemas is embedded
as a JSON schema; log time is the receive time in ns, publish time the same.
Chunks are small and the file is unbuffered, so a recorder killed mid-run
leaves every complete chunk readable (``read_messages`` falls back to a stream
read when the summary is missing).  Payloads that are not one of our messages
are kept too, on a schemaless channel.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from pcm_lib import topics
from pcm_lib.messages import ALL_MESSAGES

from .base import Service
from .bus import Bus

SCHEMAS = {m.SCHEMA: m for m in ALL_MESSAGES}


class McapLog:
    """An MCAP writer keyed by topic, with our schemas registered on first use."""

    def __init__(self, path: Path, chunk_size: int = 16 * 1024):
        self.path = Path(path)
        self._file = open(self.path, "wb", buffering=0)
        self.writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.NONE)
        self.writer.start(profile="", library="pcm")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq = 0
        self.count = 0
        self.closed = False
        self.derived = None  # (writer, key, payload, log time ns) -> None: derived channels (services.foxglove)

    def _schema_id(self, name: str | None) -> int:
        if name is None:
            return 0
        if name not in self._schemas:
            data = json.dumps(SCHEMAS[name].json_schema()).encode()
            self._schemas[name] = self.writer.register_schema(name, "jsonschema", data)
        return self._schemas[name]

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        name = None
        try:
            head = json.loads(payload)
            if isinstance(head, dict) and head.get("schema") in SCHEMAS:
                name = head["schema"]
        except (ValueError, UnicodeDecodeError):
            pass
        chan_key = (key, name or "")
        if chan_key not in self._channels:
            enc = "json" if name else "application/octet-stream"
            self._channels[chan_key] = self.writer.register_channel(key, enc, self._schema_id(name))
        t = log_time_ns if log_time_ns is not None else time.time_ns()
        self._seq += 1
        self.writer.add_message(self._channels[chan_key], t, payload, t, self._seq)
        self.count += 1
        if self.derived is not None:
            self.derived(self.writer, key, payload, t)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.writer.finish()
            self._file.close()


class RecorderService(Service):
    def __init__(self, bus: Bus, run_id: str, path: Path):
        super().__init__(bus, run_id, "recorder")
        self.log_file = McapLog(path)
        self.stop = asyncio.Event()

    def _on_any(self, key: str, payload: bytes) -> None:
        if not self.log_file.closed:
            self.log_file.write(key, payload)

    async def run(self) -> None:
        self.bus.subscribe(topics.everything(self.run_id), self._on_any)
        self.announce()
        await self.stop.wait()
        self.log_file.close()


def read_messages(path: Path) -> Iterator[tuple[str, str | None, int, bytes]]:
    """(topic, schema name, log time ns, payload) of every message, even from a truncated file."""
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                yield channel.topic, (schema.name if schema else None), msg.log_time, msg.data
            return
        except (McapError, EOFError, ValueError, AssertionError):
            pass
    yield from _stream_messages(path)


def _stream_messages(path: Path) -> Iterator[tuple[str, str | None, int, bytes]]:
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, rec.schema_id)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    topic, sid = channels[rec.channel_id]
                    yield topic, schemas.get(sid), rec.log_time, rec.data
        except (McapError, EOFError, ValueError, AssertionError):
            return  # the incomplete tail
