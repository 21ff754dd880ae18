"""The run's table on the terminal: one line per tick, once its messages are in (TickTable)."""

from __future__ import annotations

from pcm_lib.simulation import TickRecord
from pcm_lib.trajectory import Trajectory


class TickTable:
    """Prints one line per tick once its state and every acting agent's diagnostics are in.

    Up to ``WIDE_UP_TO`` agents, five columns each (fe, valence, move, x, y); beyond,
    a compact form: one 9-character cell per agent, its move's initial and its
    valence (a line of 5 + 10 N characters: 65 for six agents, 165 for sixteen;
    ``trajectory.json`` keeps every value).  A person's line waits for its move
    and the valence it expressed with it; a valence that never came is '-'.
    """

    WIDE_UP_TO = 4
    CELL = 9

    def __init__(self, agents: list[str], quiet: bool = False, humans: tuple[str, ...] = (),
                 trajectory: Trajectory | None = None):
        """``trajectory``: where the messages fed go (default: a new one of these agents)."""
        self.agents = agents
        self.humans = set(humans)
        self.quiet = quiet
        self.trajectory = trajectory if trajectory is not None else Trajectory(agents=agents)
        self.printed = -1
        if not quiet:
            print("\n".join(self.header(agents)), flush=True)

    @classmethod
    def header(cls, agents: list[str]) -> list[str]:
        """The table's heading lines for these agents."""
        if len(agents) <= cls.WIDE_UP_TO:
            head = ["tick"] + [f"{a}.{k}" for a in agents for k in ("fe", "valence", "move", "x", "y")]
            return [" ".join(f"{h:>13}" for h in head)]
        legend = ("# each cell: the agent's move (s stay, f forward, l left, r right, b back; "
                  "t a person's move timed out, - no diagnostics) and its valence ('-' none expressed)")
        return [legend, " ".join([f"{'tick':>5}"] + [f"{a[-cls.CELL:]:>{cls.CELL}}" for a in agents])]

    @classmethod
    def line(cls, tick: int, cells: list[tuple[float | None, float | None, str, float, float]]) -> str:
        """One tick's line from each agent's (fe or None, valence or None, move, x, y)."""
        if len(cells) <= cls.WIDE_UP_TO:
            out = [f"{tick:13d}"]
            for fe, valence, move, x, y in cells:
                if move == "absent":
                    out += [f"{'-':>13}"] * 2 + [f"{'absent':>13}"]
                elif fe is None:  # a person: no free energy, only what it expressed and did
                    out += [f"{'(human)':>13}", f"{'-':>13}" if valence is None else f"{valence:13.6f}",
                            f"{move:>13}"]
                else:
                    out += [f"{fe:13.6f}", f"{valence:13.6f}", f"{move:>13}"]
                out += [f"{x:13.4f}", f"{y:13.4f}"]
            return " ".join(out)
        out = [f"{tick:5d}"]
        for fe, valence, move, _, _ in cells:
            out.append(f"{'-':>{cls.CELL}}" if move == "absent" else
                       f"{move[:1]}{'-':>{cls.CELL - 2}}".rjust(cls.CELL) if valence is None else
                       f"{move[:1]}{valence:+{cls.CELL - 2}.3f}".rjust(cls.CELL))
        return " ".join(out)

    def feed(self, key: str, payload: bytes) -> None:
        if self.trajectory.feed(key, payload):
            self._flush()

    def add(self, rec: TickRecord) -> None:
        """One tick of the pure loop (``simulation.run``'s ``on_tick``)."""
        self.trajectory.add(rec)
        self._flush()

    @property
    def rows(self) -> list[dict]:
        """The printed ticks as trajectory.json has them."""
        return [self.trajectory.json_row(t) for t in range(self.printed + 1)]

    def _flush(self, force: bool = False) -> None:
        traj = self.trajectory
        while True:
            t = self.printed + 1
            tk = traj.ticks.get(t)
            if tk is None or tk.poses is None:
                return
            have = {a for a, at in tk.agents.items() if at.diagnosed}
            moved = {a for a, at in tk.agents.items() if at.move is not None}
            said = {a for a, at in tk.agents.items() if at.valence is not None}
            # an agent that acted at t has its diagnostics (a person: its valence and move) of t on the way
            expected = set(tk.acted) if tk.ended else set(self.agents)
            if not force and not all((a in moved and a in said) if a in self.humans else (a in have)
                                     for a in expected):
                return
            row = traj.json_row(t)
            cells = []
            for a in self.agents:
                x, y, _ = tk.poses[a]
                r = row[a]
                if r is None and a in self.humans:  # a person who sent no move in time
                    cells.append((None, tk.agents[a].valence if a in said else None, "timed out", x, y))
                    continue
                cells.append((r["fe"], r["valence"], r["move"], x, y) if r else (None, None, "absent", x, y))
            if not self.quiet:
                print(self.line(t, cells), flush=True)
            self.printed = t

    def finish(self) -> None:
        self._flush(force=True)

