"""``pcm inspect``: a recording as a per-tick table (positions, moves, valence, FE)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from ..runtime.launcher import TickTable
from ..runtime.recorder import read_messages


def load_ticks(path: Path) -> tuple[list[str], dict[int, dict]]:
    """Per tick: world poses, and per agent its move, valence and FE, from a run.mcap."""
    ticks: dict[int, dict] = defaultdict(lambda: {"poses": {}, "agents": defaultdict(dict)})
    agents: list[str] = []
    for topic, schema, _, data in read_messages(path):
        if schema is None or schema.startswith("foxglove."):  # Foxglove's channels have no tick
            continue
        msg = json.loads(data)
        t = msg["tick"]
        if schema == "pcm.WorldState" and not msg.get("done"):
            ticks[t]["poses"] = msg["poses"]
        elif schema in ("pcm.Move", "pcm.Valence", "pcm.Diagnostics"):
            a = msg["agent"]
            if a not in agents:
                agents.append(a)
            rec = ticks[t]["agents"][a]
            if schema == "pcm.Move":
                rec["move"] = msg["move"]
            elif schema == "pcm.Valence":
                rec["valence"] = msg["valence"]
            else:
                rec["fe"] = msg["fe"]
    return sorted(agents, key=_natural), dict(ticks)


def _natural(name: str) -> tuple:
    """agent2 before agent10."""
    stem = name.rstrip("0123456789")
    return (stem, int(name[len(stem):]) if name[len(stem):] else -1)


def inspect_table(path: Path) -> str:
    if not Path(path).exists():
        raise FileNotFoundError(path)
    agents, ticks = load_ticks(path)
    if len(agents) > TickTable.WIDE_UP_TO:  # the run's compact table: each agent's move and valence
        lines = TickTable.header(agents)
        for t in sorted(ticks):
            row = ticks[t]
            cells = []
            for a in agents:
                r = row["agents"].get(a, {})
                x, y = (row["poses"].get(a) or [float("nan")] * 3)[:2]
                cells.append((r.get("fe"), r.get("valence"), r.get("move", "absent"), x, y))
            lines.append(TickTable.line(t, cells))
        lines.append(f"# {len(ticks)} ticks, agents {', '.join(agents)}")
        return "\n".join(lines)
    head = ["tick"] + [f"{a}.{k}" for a in agents for k in ("x", "y", "move", "valence", "fe")]
    lines = [" ".join(f"{h:>13}" for h in head)]
    for t in sorted(ticks):
        row = ticks[t]
        cells = [f"{t:13d}"]
        for a in agents:
            x, y = (row["poses"].get(a) or [float("nan")] * 3)[:2]
            r = row["agents"].get(a, {})
            cells += [f"{x:13.4f}", f"{y:13.4f}", f"{r.get('move', '-'):>13}",
                      f"{r['valence']:13.6f}" if "valence" in r else f"{'-':>13}",
                      f"{r['fe']:13.6f}" if "fe" in r else f"{'-':>13}"]
        lines.append(" ".join(cells))
    lines.append(f"# {len(ticks)} ticks, agents {', '.join(agents)}")
    return "\n".join(lines)
