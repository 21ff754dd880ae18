"""The recorder: every message of a run into MCAP files, and the tools to read them back.

Each key expression is an MCAP channel; each of our message schemas is embedded
as a JSON schema; log time is the receive time in ns, publish time the same.
Payloads that are not one of our messages are kept too, on a schemaless channel.

What reaches the disk, and when (docs/bus.md, "Recording"):

- Messages are gathered into a chunk in memory.  A chunk is closed and handed
  to the OS in one write when it holds ``chunk_bytes`` (16 KiB) of records, and
  at the latest ``flush_s`` (1 s) after its first message.  Each such write
  ends with an empty-summary footer (DataEnd, Footer with no summary, magic)
  that the next write overwrites, so the file on disk is at every moment a
  complete MCAP file: a recorder killed at any instant leaves a file that the
  standard reader opens (``get_summary()`` is None and ``iter_messages``
  reads it linearly) and that holds every message up to the last closed chunk.
  A killed recorder loses the open chunk: at most 16 KiB of records, received
  within the last second.
- A clean stop writes the last chunk, then the summary (statistics, chunk
  indexes) and the real footer.
- A failed write (a full disk, an I/O error) cuts the file back to its last
  complete chunk and its footer, stops the writing and reports the reason;
  nothing already on disk is touched.
- A file is never overwritten: a recorder restarted on the same directory
  continues into the next continuation file, ``run.1.mcap``, ``run.2.mcap``,
  ...; ``read_messages`` reads the whole set in order.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import struct
import time
from pathlib import Path
from typing import Callable, Iterator

from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from pcm_lib import topics
from pcm_lib.messages import ALL_MESSAGES

from .base import Service
from .bus import Bus

SCHEMAS = {m.SCHEMA: m for m in ALL_MESSAGES}
CHUNK_BYTES = 16 * 1024  # records in the open chunk before it is written
FLUSH_S = 1.0  # the open chunk is written at the latest this long after its first message
MAGIC = struct.pack("<8B", 137, 77, 67, 65, 80, 48, 13, 10)


def _empty_summary_end() -> bytes:
    """DataEnd, a Footer announcing no summary, and the closing magic: what ends every partial write."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return bytes(b.end()) + MAGIC


END = _empty_summary_end()
# what a stream read meets at a torn tail: the tail is where the recording ends
_TAIL_ERRORS = (McapError, EOFError, ValueError, AssertionError, struct.error, KeyError, IndexError,
                UnicodeDecodeError)


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, offset)
        view, offset = view[n:], offset + n


class _Sink:
    """The file under the MCAP writer: bytes are held until ``flush``, then written in one go.

    ``committed`` is the length of the data written so far; the file holds that,
    then the empty-summary end (``END``) unless the real summary was written.
    """

    def __init__(self, path: Path, fsync: bool):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)  # never overwrite a recording
        self.fsync = fsync
        self.pending = bytearray()
        self.committed = 0

    def write(self, data: bytes) -> int:
        self.pending += data
        return len(data)

    def tell(self) -> int:
        return self.committed + len(self.pending)

    def flush(self, end: bytes = END) -> None:
        if not self.pending:
            return
        try:
            _pwrite_all(self.fd, bytes(self.pending) + end, self.committed)
            if self.fsync:
                os.fsync(self.fd)
        except OSError:
            try:  # whatever part of the write landed goes; the last complete chunk ends the file again
                os.ftruncate(self.fd, self.committed)
                _pwrite_all(self.fd, END, self.committed)
            except OSError:
                pass
            raise
        self.committed += len(self.pending)
        self.pending.clear()
        if not end:
            os.ftruncate(self.fd, self.committed)

    def close(self) -> None:
        os.close(self.fd)


class McapLog:
    """An MCAP writer keyed by topic, with our schemas registered on first use.

    Never raises on I/O: a failed open or write sets ``error`` (one line, naming
    the file) and stops the log; ``flushed`` messages are on disk and readable.
    ``on_flush(log)`` is called after each chunk reaches the OS.
    """

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES, flush_s: float = FLUSH_S, fsync: bool = False,
                 on_flush: Callable[["McapLog"], None] | None = None):
        self.path = Path(path)
        self.flush_s = flush_s
        self.on_flush = on_flush
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._seq = 0
        self.count = 0  # messages handed to the writer
        self.flushed = 0  # messages on disk
        self.chunks = 0
        self._open_since: float | None = None  # monotonic time of the open chunk's first message
        self.error: str | None = None
        self.closed = False
        self.taken = False  # the file existed: nothing was written
        self.derived = None  # (writer, key, payload, log time ns) -> None: derived channels (services.tools.foxglove)
        try:
            self._sink = _Sink(self.path, fsync)
        except OSError as exc:
            self.taken = isinstance(exc, FileExistsError)
            self._sink = None
            self._fail(exc, "cannot create")
            return
        self.writer = Writer(self._sink, chunk_size=chunk_bytes, compression=CompressionType.NONE)
        try:
            self.writer.start(profile="", library="pcm")
            self._sink.flush()
        except OSError as exc:
            self._fail(exc)
            with contextlib.suppress(OSError):  # not even its header: no file rather than an empty one
                self.path.unlink()

    @classmethod
    def next_in_set(cls, main: Path, **kw) -> "McapLog":
        """A new file of the recording set of ``main``: ``main`` itself, else its next free continuation."""
        main = Path(main)
        n = max((_continuation_index(main, f) + 1 for f in recording_files(main)), default=0)
        while True:
            log = cls(main if n == 0 else continuation_path(main, n), **kw)
            if not log.taken:
                return log
            n += 1  # another recorder took that name between the listing and the open

    def _fail(self, exc: OSError, what: str = "write failed") -> None:
        self.error = f"{self.path}: {what}: {exc.strerror or exc}"
        self.closed = True
        if self._sink is not None:
            try:
                self._sink.close()
            except OSError:
                pass

    def _schema_id(self, name: str | None) -> int:
        if name is None:
            return 0
        if name not in self._schemas:
            data = json.dumps(SCHEMAS[name].json_schema()).encode()
            self._schemas[name] = self.writer.register_schema(name, "jsonschema", data)
        return self._schemas[name]

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        if self.closed:
            return
        name = None
        try:
            head = json.loads(payload)
            if isinstance(head, dict) and head.get("schema") in SCHEMAS:
                name = head["schema"]
        except (ValueError, UnicodeDecodeError):
            pass
        try:
            chan_key = (key, name or "")
            if chan_key not in self._channels:
                enc = "json" if name else "application/octet-stream"
                self._channels[chan_key] = self.writer.register_channel(key, enc, self._schema_id(name))
            t = log_time_ns if log_time_ns is not None else time.time_ns()
            self._seq += 1
            self.writer.add_message(self._channels[chan_key], t, payload, t, self._seq)
            self.count += 1
            if self.derived is not None:  # its messages go into the same open chunk
                self.derived(self.writer, key, payload, t)
            if self._open_since is None:
                self._open_since = time.monotonic()
            if self._sink.pending:  # the writer closed a full chunk
                self._flushed()
            elif time.monotonic() - self._open_since >= self.flush_s:
                self.writer.flush()
                self._flushed()
        except OSError as exc:
            self._fail(exc)

    def tick(self) -> None:
        """Write the open chunk if its first message is ``flush_s`` old (call at least that often)."""
        if self.closed or self._open_since is None or time.monotonic() - self._open_since < self.flush_s:
            return
        try:
            self.writer.flush()
            self._flushed()
        except OSError as exc:
            self._fail(exc)

    def _flushed(self) -> None:
        self._sink.flush()
        self.flushed = self.count
        self.chunks += 1
        self._open_since = None
        if self.on_flush is not None:
            self.on_flush(self)

    def close(self) -> None:
        """The last chunk, then the summary and footer; the file is complete."""
        if self.closed:
            return
        try:
            self.writer.flush()  # the last chunk first: a summary that does not fit loses only itself
            self._sink.flush()
            self.flushed = self.count
            self.writer.finish()
            self._sink.flush(end=b"")
        except OSError as exc:
            self._fail(exc)
            return
        self.closed = True
        self._sink.close()


class RecorderService(Service):
    """Every message of its run into a new file of the recording set of ``path``.

    Its Status names its file: ``recording`` after each chunk written (detail
    ``FILE: N messages on disk``), ``done`` at a clean stop, ``failed`` with the
    reason when the file cannot be written (it then ends, and ``run`` returns 1).
    A stop (its task cancelled) is a recorder's normal end: it closes its file
    whole and ``run`` returns 0.
    """

    def __init__(self, bus: Bus, run_id: str, path: Path, flush_s: float = FLUSH_S, fsync: bool = False):
        super().__init__(bus, run_id, "recorder")
        self.log_file = McapLog.next_in_set(path, flush_s=flush_s, fsync=fsync, on_flush=self._report)
        self._failed = asyncio.Event()  # a write failed: the recording ends
        self._reported_end = False

    def _on_any(self, key: str, payload: bytes) -> None:
        if not self.log_file.closed:
            self.log_file.write(key, payload)
            if self.log_file.error:
                self._failed.set()

    def _report(self, log: McapLog) -> None:
        if log.error:
            self.status("failed", detail=f"{log.error}; " + (f"{log.flushed} messages readable in {log.path.name}"
                                                            if log.path.exists() else "no file written"))
        elif log.closed:
            self.status("done", detail=f"{log.path.name}: {log.count} messages, complete")
        else:
            self.status("recording", detail=f"{log.path.name}: {log.flushed} messages on disk")

    async def run(self) -> int:
        log = self.log_file
        if log.error is None:
            self.subscribe_raw(topics.everything(self.run_id), self._on_any)  # size limits: pcm_lib.limits
            self.announce()
            self._report(log)
        try:
            while log.error is None:
                try:
                    await asyncio.wait_for(self._failed.wait(), log.flush_s)
                except asyncio.TimeoutError:
                    log.tick()
        except asyncio.CancelledError:
            pass  # stopped: the recorder's normal end
        self.close()
        if log.error:
            self.log.error("recording stopped: %s; %s", log.error, f"{log.flushed} messages readable in {log.path}"
                           if log.path.exists() else "no file written")
            return 1
        return 0

    def close(self) -> None:
        """The file closed whole (the last chunk, the summary, the footer), and the final Status said once."""
        if self._reported_end:
            return
        self._reported_end = True
        self.log_file.close()
        self._report(self.log_file)


# --- reading ------------------------------------------------------------------------


def continuation_path(main: Path, n: int) -> Path:
    """``run.mcap`` -> ``run.<n>.mcap``."""
    main = Path(main)
    return main.with_name(f"{main.stem}.{n}{main.suffix}")


def _continuation_index(main: Path, f: Path) -> int:
    if f.name == main.name:
        return 0
    return int(f.name[len(main.stem) + 1: -len(main.suffix) or None])


def clear_recording(out: Path) -> None:
    """A run directory ready for a new recording: created, and a former run's recording set removed."""
    out.mkdir(parents=True, exist_ok=True)
    for stale in recording_files(out / "run.mcap"):
        stale.unlink()


def recording_files(path: Path) -> list[Path]:
    """The recording set of a run, in order: ``run.mcap``, ``run.1.mcap``, ``run.2.mcap``, ...

    ``path`` is the set's main file or the run directory (for ``run.mcap``); a
    file that is not a main file (``run.1.mcap``) is its own set.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "run.mcap"
    if re.fullmatch(r".+\.\d+\.mcap", path.name):
        return [path] if path.exists() else []
    pattern = re.compile(re.escape(path.stem) + r"\.(\d+)" + re.escape(path.suffix))
    more = sorted(((int(m.group(1)), f) for f in path.parent.glob(f"{path.stem}.*{path.suffix}")
                   if (m := pattern.fullmatch(f.name))), key=lambda x: x[0])
    return ([path] if path.exists() else []) + [f for _, f in more]


def read_messages(path: Path) -> Iterator[tuple[str, str | None, int, bytes]]:
    """(topic, schema name, log time ns, payload) of every message of a recording set, in file order.

    A file without its summary (a killed or failed recorder) is read linearly up
    to its last complete chunk; a torn tail ends that file's messages.
    """
    files = recording_files(path)
    if not files:
        raise FileNotFoundError(path)
    for f in files:
        yield from _file_messages(f)


def _file_messages(path: Path) -> Iterator[tuple[str, str | None, int, bytes]]:
    done = 0
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            if reader.get_summary() is not None:
                for schema, channel, msg in reader.iter_messages(log_time_order=False):
                    yield channel.topic, (schema.name if schema else None), msg.log_time, msg.data
                    done += 1
                return
        except _TAIL_ERRORS:
            pass
    for i, m in enumerate(_stream_messages(path)):
        if i >= done:
            yield m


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
        except _TAIL_ERRORS:
            return  # the incomplete tail


def recording_info(path: Path) -> dict:
    """One file of a recording set as the standard reader sees it: messages, summary present, size.

    ``messages`` is counted by ``mcap.reader`` (its indexed read when the
    summary is there, else its linear read); ``summary`` says whether the file
    was finished (summary and footer written); ``torn_tail`` that the read
    stopped at an incomplete record (the count is then the messages before it).
    """
    info = {"file": Path(path).name, "bytes": Path(path).stat().st_size, "messages": 0, "summary": False,
            "torn_tail": False}
    with open(path, "rb") as f:
        try:
            info["summary"] = make_reader(f).get_summary() is not None
            footer = True
        except (*_TAIL_ERRORS, OSError):
            footer = False
        f.seek(0)
        try:
            reader = make_reader(f) if footer else make_reader(_Unseekable(f))
            for _ in reader.iter_messages(log_time_order=False):
                info["messages"] += 1
        except _TAIL_ERRORS:
            info["torn_tail"] = True
    return info


class _Unseekable:
    """A file seen as a stream (the standard reader's non-seeking path)."""

    def __init__(self, f):
        self._f = f

    def read(self, n: int = -1) -> bytes:
        return self._f.read(n)

    def seekable(self) -> bool:
        return False


__all__ = ["McapLog", "RecorderService", "read_messages", "recording_files", "recording_info", "continuation_path",
           "CHUNK_BYTES", "FLUSH_S"]
