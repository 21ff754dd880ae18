"""The robot's end of pycozmo's UDP link to one engine: frames, sequence numbers, acknowledgements, resends.

Sequence numbers follow ``pycozmo.frame``: a frame's ``seq`` is the last in-sequence packet
it carries (for an out-of-band frame: the last one sent).  Events and ping replies go OUT OF
BAND: a frame whose packets take no sequence number.  pycozmo's own
``Connection(server=True)`` puts them in its reliable window instead, and its client then
rejects them.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

try:
    from pycozmo.frame import Frame
    from pycozmo.protocol_declaration import FrameType, MAX_SEQ, OOB_SEQ
except ImportError as exc:  # pragma: no cover - the 'cozmo' extra
    raise ImportError("the fake Cozmo speaks pycozmo's protocol: pip install 'pcm[cozmo]'") from exc

RESEND_AFTER_S = 0.1  # unacknowledged packets go again after this long


class EngineLink:
    """A loopback UDP socket and the link state with the engine that last sent RESET."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self.addr = (host, port)
        self.sock: socket.socket | None = None
        self.reset()

    def reset(self, engine: tuple[str, int] | None = None) -> None:
        """Forget the link (a RESET from ``engine``, or a disconnect when None)."""
        self.engine = engine  # the engine's address, once it has sent RESET
        self.next_seq = 0  # our next in-sequence packet
        self.unacked: dict[int, object] = {}  # seq -> packet, resent until the engine acks it
        self.last_resend = 0.0
        self.expected = 0  # the engine's next in-sequence packet
        self.ack = OOB_SEQ  # last in-sequence packet of the engine we received

    def open(self) -> tuple[str, int]:
        """Bind the socket; the address it is bound to."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(self.addr)
        self.sock.setblocking(False)
        self.addr = self.sock.getsockname()
        return self.addr

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()

    # -- receiving ---------------------------------------------------------------------------
    def drain(self, on_reset: Callable[[tuple[str, int]], None], on_packet: Callable[[object], None]) -> None:
        """Read every waiting datagram: ``on_reset(addr)`` for a RESET (the link is reset to that
        engine first), ``on_packet(pkt)`` for each new packet of the engine, in sequence."""
        while True:
            try:
                raw, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            try:
                frame = Frame.from_bytes(raw)
            except Exception:  # noqa: BLE001 - a robot ignores what it cannot parse
                continue
            if frame.type == FrameType.RESET:
                self.reset(addr)
                on_reset(addr)
                continue
            if addr != self.engine:
                continue
            if frame.type == FrameType.PING:
                self.send_raw(Frame(FrameType.PING, OOB_SEQ, OOB_SEQ, self.ack, frame.pkts).to_bytes())
                continue
            if frame.type not in (FrameType.ENGINE, FrameType.ENGINE_ACT):
                continue
            self._acknowledged(frame.ack)
            for pkt in frame.pkts:
                if not pkt.is_oob():
                    if pkt.seq != self.expected:
                        continue  # a resend we already have, or a gap the engine will fill
                    self.expected = (self.expected + 1) % MAX_SEQ
                    self.ack = pkt.seq
                on_packet(pkt)
            self.send_oob([])  # carry the ack at once

    def _acknowledged(self, ack: int) -> None:
        if ack == OOB_SEQ:
            return
        for seq in list(self.unacked):
            if (ack - seq) % MAX_SEQ < MAX_SEQ // 2:
                del self.unacked[seq]

    # -- sending -----------------------------------------------------------------------------
    def resend_if_due(self, now: float) -> None:
        if self.unacked and now - self.last_resend > RESEND_AFTER_S:
            self.send_reliable([], resend=True)

    def send_reliable(self, pkts: list, resend: bool = False) -> None:
        if resend:
            seqs = sorted(self.unacked, key=lambda s: (s - self.next_seq) % MAX_SEQ)
            first, items = (seqs[0] if seqs else self.next_seq), [self.unacked[s] for s in seqs]
        else:
            first, items = self.next_seq, pkts
            for p in pkts:
                self.unacked[self.next_seq] = p
                self.next_seq = (self.next_seq + 1) % MAX_SEQ
        if not items:
            return
        last = (first + len(items) - 1) % MAX_SEQ
        self.last_resend = time.monotonic()
        self.send_raw(Frame(FrameType.ROBOT, first, last, self.ack, items).to_bytes())

    def send_oob(self, pkts: list) -> None:
        last_sent = (self.next_seq - 1) % MAX_SEQ if self.next_seq else OOB_SEQ
        self.send_raw(Frame(FrameType.ROBOT, self.next_seq, last_sent, self.ack, pkts).to_bytes())

    def send_raw(self, raw: bytes) -> None:
        if self.engine is None:
            return
        try:
            self.sock.sendto(raw, self.engine)
        except OSError:
            pass
