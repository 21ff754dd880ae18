"""Whether a run's records are what happened, by the minds the run names (``RecordCheck``).

The world's states say which move it applied of each agent (``WorldState.moves``);
an agent's diagnostics and mind record say which move its mind chose and, by
``mind_digest``, which mind chose it (``services.agent.identity``).  Fed every
world state, diagnostics and mind record of a run, ``RecordCheck`` says per
tick and agent how they disagree: a move applied without a mind record, a
recorded decision that is not the move applied, two different records of one
kind, a record from a mind launched otherwise than the run's.
"""

from __future__ import annotations

from pcm_lib.messages import Diagnostics, MindMsg, WorldState
from pcm_lib.trajectory import Trajectory, natural

#: what the check reads of an agent's messages, by the last part of their key
RECORDS = {"diagnostics": Diagnostics, "mind": MindMsg}
LABEL = {"diagnostics": "diagnostics", "mind": "mind record"}


def nothing_amiss() -> dict:
    """``RecordCheck.amiss`` of a tick whose records agree with what happened (or of a run not checked)."""
    return {"mind_unrecorded": [], "misrecorded": {}, "foreign": {}}


class RecordCheck:
    """Every record of a run's agents, and the moves its world applied, as heard.

    ``minds``: each agent the run has a mind play -> the ``mind_digest`` it was launched with (a
    person's agent has none, and publishes no record).  A message that does not decode, or speaks for
    someone else than its key's agent, is no record (``Trajectory.decode``).
    """

    def __init__(self, minds: dict[str, str]):
        self.minds = dict(minds)
        self.applied: dict[int, dict[str, str]] = {}  # tick -> agent -> the move the world applied
        # tick -> agent -> kind -> {hash of the payload: (the move it says, the digest it gives)}
        self.said: dict[int, dict[str, dict[str, dict[int, tuple[str, str | None]]]]] = {}
        self._decoder = Trajectory()  # its decode only

    def feed(self, key: str, payload: bytes) -> None:
        """One message of the bus: a world state, or an agent's diagnostics or mind record."""
        msg = self._decoder.decode(key, payload, RECORDS)
        if isinstance(msg, WorldState):
            if msg.tick > 0:
                self.applied[msg.tick - 1] = dict(msg.moves)
        elif msg is not None:
            kind = key.rsplit("/", 1)[-1]
            said = msg.chosen if isinstance(msg, MindMsg) else msg.move
            records = self.said.setdefault(msg.tick, {}).setdefault(msg.agent, {}).setdefault(kind, {})
            records[hash(payload if isinstance(payload, str) else bytes(payload))] = (said, msg.mind_digest)

    def amiss(self, t: int, acted: tuple[str, ...] | list[str]) -> dict:
        """What is amiss with tick ``t`` whose world acted on the moves of ``acted``: ``mind_unrecorded`` (the
        agents whose move was applied and whose mind record never came), ``misrecorded`` (agent -> how its
        records of the tick disagree with the move applied or with each other) and ``foreign`` (agent ->
        which of its records of the tick came from a mind other than the one the run names)."""
        agents = sorted(set(self.minds) | set(self.said.get(t, {})), key=natural)
        unminded = [a for a in agents if a in self.minds and a in acted and not self._of(a, t, "mind")]
        misrecorded = {a: why for a in agents if (why := self._misrecorded(a, t, a in acted))}
        foreign = {a: why for a in agents if (why := self._foreign(a, t))}
        return {"mind_unrecorded": unminded, "misrecorded": misrecorded, "foreign": foreign}

    def _of(self, agent: str, t: int, kind: str) -> list[tuple[str, str | None]]:
        return list(self.said.get(t, {}).get(agent, {}).get(kind, {}).values())

    def _misrecorded(self, agent: str, t: int, acted: bool) -> str:
        if agent not in self.minds:
            return ""
        why = [f"{len(said)} different {kind} messages of the tick"
               for kind in RECORDS if len(said := self._of(agent, t, kind)) > 1]
        applied = self.applied.get(t, {}).get(agent)
        if acted and applied is None:
            why.append("the world did not say which move it applied")
        by_move: dict[str, list[str]] = {}
        for kind in RECORDS:
            for move, _ in self._of(agent, t, kind):
                by_move.setdefault(move, []).append(LABEL[kind])
        for move, kinds in by_move.items():
            records = " and ".join(dict.fromkeys(kinds))
            if not acted:
                why.append(f"its {records} said {move!r}, and the world applied no move of it")
            elif applied is not None and move != applied:
                why.append(f"the world applied {applied!r}, its {records} said {move!r}")
        return "; ".join(why)

    def _foreign(self, agent: str, t: int) -> str:
        want = self.minds.get(agent)
        why = []
        for kind in RECORDS:
            for digest in dict.fromkeys(d for _, d in self._of(agent, t, kind)):
                if want is None:
                    why.append(f"its {LABEL[kind]} came from a mind of {agent}, and the run names none")
                elif digest is None:
                    why.append(f"its {LABEL[kind]} gave no mind_digest")
                elif digest != want:
                    why.append(f"its {LABEL[kind]} came from a mind launched otherwise (digest {digest}, "
                               f"the run's {want})")
        return "; ".join(why)
