"""``pcm inspect``: a recording as a per-tick table (positions, moves, valence, FE), and what of it could
not be read: a file that is not MCAP is refused, an unfinished file's torn tail is said."""

from __future__ import annotations

from pathlib import Path

from pcm_lib.trajectory import Trajectory

from ..runtime.recorder import read_messages, recording_files, recording_info
from ..runtime.tick_table import TickTable

MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file (the MCAP specification, "Magic")


class RecordingError(ValueError):
    """A file that is not a recording (one line, naming it)."""


def check_recording(path: Path) -> list[Path]:
    """The files of the recording set at ``path`` (``recording_files``); FileNotFoundError if there is none,
    RecordingError naming the first that does not start as an MCAP file does."""
    files = recording_files(path)
    if not files:
        raise FileNotFoundError(path)
    for f in files:
        with open(f, "rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordingError(f"{f}: not an MCAP recording (a run's run.mcap starts with MCAP's magic bytes)")
    return files


def torn_notes(files: list[Path], last_tick: int | None) -> list[str]:
    """One line per file of the set that the standard reader could not read to its end: a torn tail (an
    unfinished record), or no summary (its recorder never finished it); the table holds what is whole."""
    notes = []
    for i, f in enumerate(files):
        info = recording_info(f)
        if info["summary"] and not info["torn_tail"]:
            continue
        what = ("its tail is torn (an unfinished record)" if info["torn_tail"]
                else "unfinished (no summary: its recorder stopped)")
        if i + 1 < len(files):
            notes.append(f"# {f.name}: {what}; {files[i + 1].name} continues the recording")
        else:
            after = f"after tick {last_tick}" if last_tick is not None else "before its first tick"
            notes.append(f"# {f.name}: {what} {after}; the ticks after it are not in the recording")
    return notes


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
    """The per-tick table of the recording at ``path`` and its closing lines: the count of ticks and agents,
    then ``torn_notes``."""
    if not Path(path).exists():
        raise FileNotFoundError(path)
    files = check_recording(path)
    agents, ticks = load_ticks(path)
    notes = torn_notes(files, max(ticks) if ticks else None)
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
        return "\n".join(lines + notes)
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
    return "\n".join(lines + notes)
