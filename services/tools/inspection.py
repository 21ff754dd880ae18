"""``pcm inspect``: a recording as a per-tick table (positions, moves, valence, FE)."""

from __future__ import annotations

from pathlib import Path

from pcm_lib.trajectory import Trajectory

from ..runtime.tick_table import TickTable
from ..runtime.recorder import read_messages


def load_trajectory(path: Path) -> Trajectory:
    """The trajectory a run.mcap (or its directory) holds: the world's states and the agents' messages."""
    traj = Trajectory()
    for topic, schema, _, data in read_messages(path):
        if schema is not None and schema.startswith("pcm."):  # Foxglove's channels have no tick
            traj.feed(topic, data)
    return traj


def load_ticks(path: Path) -> tuple[list[str], dict[int, dict]]:
    """Per tick: world poses, and per agent its move, valence and FE, from a run.mcap."""
    traj = load_trajectory(path)
    ticks = {}
    for tk in traj.played():
        agents = {a: {k: v for k, v in (("move", at.move), ("valence", at.valence), ("fe", at.fe)) if v is not None}
                  for a, at in tk.agents.items()}
        ticks[tk.tick] = {"poses": {n: list(p) for n, p in tk.poses.items()}, "agents": agents}
    return traj.agents, ticks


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
