"""The largest payload a subscriber accepts on each topic, in bytes (documented in docs/bus.md).

Every message of a run is a few hundred bytes (situation 4: a world state 428 B, an
observation 526 B, diagnostics 771 B).  The limits leave room for scenes of hundreds of
entities and stop anything larger before it is decoded or recorded: a 10 MB payload is
counted and dropped without being copied out of the transport.
"""

from __future__ import annotations

from . import topics

KIB = 1024

#: per topic (``topics.kind_of``); any other key gets ``DEFAULT_MAX_PAYLOAD``
MAX_PAYLOAD: dict[str, int] = {
    "world/state": 64 * KIB,
    "agent/observation": 64 * KIB,
    "agent/diagnostics": 256 * KIB,
    "agent/mind": 256 * KIB,
    "agent/move": 4 * KIB,
    "agent/valence": 4 * KIB,
    "status": 16 * KIB,
    "robot/command": 4 * KIB,
    "robot/outcome": 4 * KIB,
    "robot/pose": 4 * KIB,
    "robot/heartbeat": 4 * KIB,
    "robot/stop": 4 * KIB,
    "estop": 4 * KIB,
}
DEFAULT_MAX_PAYLOAD = 4 * KIB


def max_payload(key: str) -> int:
    """The size limit of a concrete key's topic."""
    return MAX_PAYLOAD.get(topics.kind_of(key) or "", DEFAULT_MAX_PAYLOAD)
