"""``pcm explain``: one agent's decision at one tick of a recording, in words and numbers.

It reads the agent's ``pcm.Mind`` message of that tick from ``run.mcap`` and
prints each first move with its best path's FE, the chosen one and its margin,
the imagined path (the subject's moves and the others' predicted ones), the
summands of the chosen path's cost by perspective and entity (they add up to
the path's FE: ``planning.cost_terms``, recorded by the agent), how they differ
from those of the best path under the next best first move (they add up to
minus the margin), the preferences it attributes, and where the world the
subject attributes to another agent differs from its own.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pcm_lib.messages import Diagnostics, MessageError, MindMsg

from ..runtime.recorder import read_messages

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Terms shown one by one; the rest are summed on one line.
TOP_TERMS = 10
#: An attributed object's pose is reported when it is this far (m) from the subject's own belief.
BELIEF_GAP_M = 0.01


class ExplainError(ValueError):
    """A recording, agent or tick that cannot be explained (one line, exit 2)."""


def load_decision(path: Path, agent: str, tick: int) -> tuple[MindMsg, float | None]:
    """The agent's ``pcm.Mind`` message of ``tick``, and the FE of its present field at that tick (its
    ``pcm.Diagnostics`` ``fe``: what ``pcm run``, ``pcm inspect`` and the view show; None if not recorded)."""
    path = Path(path)
    if not path.exists():
        raise ExplainError(f"{path}: no such file")
    main = path / "run.mcap" if path.is_dir() else path
    if main.is_file():
        with open(main, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise ExplainError(f"{main}: not a recording (no MCAP header)")
    found: MindMsg | None = None
    present: float | None = None
    agents: set[str] = set()
    ticks: set[int] = set()
    minds = seen = 0
    try:
        for _, schema, _, data in read_messages(path):
            seen += 1
            if schema == Diagnostics.SCHEMA:
                head = json.loads(data)
                if head.get("agent") == agent and head.get("tick") == tick:
                    present = float(head["fe"])
            if schema != MindMsg.SCHEMA:
                continue
            minds += 1
            head = json.loads(data)
            agents.add(head.get("agent"))
            if head.get("agent") == agent:
                ticks.add(head.get("tick"))
                if head.get("tick") == tick:
                    found = MindMsg.decode(data)  # the last of repeats (a tick said again) is kept
    except MessageError as exc:
        raise ExplainError(f"{path}: a malformed mind message: {exc}") from None
    except FileNotFoundError:
        raise ExplainError(f"{path}: no run.mcap there") from None
    except Exception as exc:  # the mcap reader's own errors: not a recording
        raise ExplainError(f"{path}: not a recording ({type(exc).__name__}: {exc})") from None
    if minds == 0:
        raise ExplainError(f"{path}: no pcm.Mind messages among its {seen} messages (a recording made without "
                           "them, or cut short)")
    if agent not in agents:
        raise ExplainError(f"{path}: no agent {agent!r} (agents with a mind: {', '.join(sorted(agents))})")
    if found is None:
        raise ExplainError(f"{path}: {agent} has no mind message at tick {tick} "
                           f"(ticks {min(ticks)}..{max(ticks)})")
    return found, present


def term_label(msg: MindMsg, viewer: int, entity: int) -> str:
    """'your own perspective of cube1', "agent2's perspective of you", ..."""
    names, me = msg.entities, msg.entities.index(msg.agent)
    what = "you" if entity == me else names[entity]
    who = "your own" if viewer == me else f"{names[viewer]}'s"
    return f"{who} perspective of {what}"


def path_terms(msg: MindMsg) -> list[tuple[str, float]]:
    """The chosen path's cost summands summed over its steps, by (perspective, entity), largest first."""
    e = len(msg.entities)
    totals: dict[tuple[int, int], float] = {}
    for step in msg.path:
        for b, row in enumerate(step.terms):
            for ent in range(e):
                if row[ent] != 0.0:
                    totals[(b, ent)] = totals.get((b, ent), 0.0) + row[ent]
    ranked = sorted(totals.items(), key=lambda kv: -abs(kv[1]))
    return [(term_label(msg, b, ent), v) for (b, ent), v in ranked]


def explain(msg: MindMsg, top: int = TOP_TERMS, present_fe: float | None = None) -> str:
    """The decision of ``msg`` as text; ``present_fe``: the FE of the agent's present field at that tick."""
    lines = [f"{msg.agent} at tick {msg.tick}: moves {msg.chosen}"]
    if present_fe is not None:
        lines.append(f"FE of its present field: {present_fe:.6f} (what pcm run, pcm inspect and the view show); "
                     "the FEs below are of imagined paths")
    if not msg.planned:
        lines.append("held in place by the scene: no plan was made this tick")
        lines += _beliefs(msg)
        return "\n".join(lines)
    order = sorted(range(len(msg.moves)), key=lambda i: msg.first_move_fe[i])
    lines.append(f"FE of the best path (dp = {msg.dp}) under each first move:")
    for i in order:
        mark = "  <- chosen" if msg.moves[i] == msg.chosen else ""
        lines.append(f"  {msg.moves[i]:<10} {msg.first_move_fe[i]:.6f}{mark}")
    rest = [i for i in order if msg.moves[i] != msg.chosen]
    if rest:
        lines.append(f"margin: {msg.margin:+.6f} over {msg.moves[rest[0]]} (the next best first move)"
                     + ("  (a tie, broken at random)" if msg.margin is not None and msg.margin <= 1e-9 else ""))
    me = msg.agent
    lines.append("the imagined path:")
    before = msg.own[me]
    blocked = False
    for k, step in enumerate(msg.path, start=1):
        x, y, th = step.poses[me]
        held = step.move != "stay" and tuple(step.poses[me]) == tuple(before)  # nothing moved: blocked in imagination
        pred = ", ".join(f"{o} {m}" for o, m in step.predicted.items())
        blocked = blocked or held
        lines.append(f"  step {k}: {step.move + (' (blocked)' if held else ''):<18} -> ({x:+.3f}, {y:+.3f}, "
                     f"{th:+.2f} rad)  C_s {step.cost:.6f}" + (f"  predicted: {pred}" if pred else ""))
        before = step.poses[me]
    if blocked:
        lines.append("  (blocked: in imagination, where a step is imagined_step_scale + imagined_step_growth (k - 1) times"
                     " the world's at depth k (docs/model.md);"
                     " the same move may go through in the world)")
    terms = path_terms(msg)
    total = sum(v for _, v in terms)
    steps = f"{msg.dp} steps" if msg.dp > 1 else "step"
    lines.append(f"the chosen path's FE {msg.fe:.6f} = sum over its {steps} of C_s / {msg.dp}, by term:")
    shown, hidden = terms[:top], terms[top:]
    width = max(len(label) for label, _ in terms) if terms else 0
    for label, v in shown:
        lines.append(f"  {label + ':':<{width + 1}} {v:+.6f}")
    if hidden:
        lines.append(f"  {'the other ' + str(len(hidden)) + ' terms:':<{width + 1}} {sum(v for _, v in hidden):+.6f}")
    lines.append(f"  {'sum of the terms:':<{width + 1}} {total:+.6f}  (path FE {msg.fe:.6f})")
    if msg.rival is not None:
        lines += _against(msg, top)
    lines += _beliefs(msg)
    return "\n".join(lines)


def _against(msg: MindMsg, top: int) -> list[str]:
    """What the choice won on: the chosen path's terms minus those of the best path under the next best first move."""
    rival = msg.rival
    e = len(msg.entities)
    diff: dict[tuple[int, int], float] = {}
    for step in msg.path:
        for b, row in enumerate(step.terms):
            for ent in range(e):
                diff[(b, ent)] = diff.get((b, ent), 0.0) + row[ent]
    for b, row in enumerate(rival.terms):
        for ent in range(e):
            diff[(b, ent)] = diff.get((b, ent), 0.0) - row[ent]
    ranked = sorted(((k, v) for k, v in diff.items() if v != 0.0), key=lambda kv: -abs(kv[1]))
    labels = [(term_label(msg, b, ent), v) for (b, ent), v in ranked]
    marked = [m + (" (blocked)" if k < len(rival.blocked) and rival.blocked[k] else "") for k, m in enumerate(rival.moves)]
    out = [f"against {' -> '.join(marked)} (the best path under {rival.moves[0]}, FE {rival.fe:.6f}), "
           f"the chosen path's terms differ by:"]
    width = max((len(label) for label, _ in labels), default=0)
    for label, v in labels[:top]:
        out.append(f"  {label + ':':<{width + 1}} {v:+.9f}")
    if labels[top:]:
        out.append(f"  {'the other ' + str(len(labels) - top) + ' terms:':<{width + 1}} "
                   f"{sum(v for _, v in labels[top:]):+.9f}")
    out.append(f"  {'sum (minus the margin):':<{width + 1}} {sum(v for _, v in labels):+.9f}")
    return out


def _beliefs(msg: MindMsg) -> list[str]:
    """The preferences the subject attributes, and where the world it attributes to another differs from its own."""
    out = []
    me = msg.entities.index(msg.agent)
    lines = ["preferences p_{s,a,e} (the certainty c_{s,a,e} of the last update):"]
    for a, row in enumerate(msg.prefs):
        who = "you" if a == me else msg.entities[a]
        cells = ", ".join(f"{'you' if e == me else n} {row[e]:.3f}"
                          + (f" (c {msg.certainty[a][e]:.4f})" if a != me else "")
                          for e, n in enumerate(msg.entities) if e != a)
        lines.append(f"  {who}: {cells}")
    for other, world in msg.attributed.items():
        for name, (x, y, _) in world.items():
            ox, oy, _ = msg.own[name]
            if ((x - ox) ** 2 + (y - oy) ** 2) ** 0.5 > BELIEF_GAP_M:
                out.append(f"  {other} believes {name} at ({x:+.3f}, {y:+.3f}); "
                           f"you believe it at ({ox:+.3f}, {oy:+.3f})")
    if out:
        return lines + ["the world you attribute to the others differs from yours:"] + out
    return lines + (["the world you attribute to the others is your own"] if msg.attributed else [])


def main(recording: str, agent: str, tick: int) -> int:
    try:
        msg, present = load_decision(Path(recording), agent, tick)
        print(explain(msg, present_fe=present))
    except ExplainError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
