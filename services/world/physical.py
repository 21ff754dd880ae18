"""The agents whose bodies are robots, as the world moves them, and how a tick's moves reach every body.

A robot's pose in the model is its gateway's measured one, taken before every
tick and after every move.  A tick's moves are applied to the simulated bodies
first (``World.step``); then every robot that moves is sent its move as a
closed-loop motion and they move together, the tick waiting until each is done
or has failed (or ``move_timeout_s`` passed).  The model's own collision check
comes first: a move the model blocks (say, into a simulated cube) is sent
without its translation.  Before the first tick every robot must be localised
to ``start_sigma_m`` (the progress is printed every ``progress_s``, and a robot that starts
away from its placement is named: ``placement``); while the run lasts the heartbeat runs (``robots.RobotBodies``).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Callable

from pcm_lib.world import TickStart, World

from ..cozmo_gateway.placement import off_placement, placement_line
from ..runtime.base import Service, wait_until
from ..cozmo_gateway.robot_launch import BODY_REASONS
from .robots import RobotBodies


def say(line: str) -> None:
    """A line for the person at the run's terminal (the world's output is the launcher's)."""
    print(f"# {line}", flush=True)


class PhysicalAgents:
    def __init__(self, service: Service, world: World, agents: list[str], physical: tuple[str, ...],
                 changed: asyncio.Event, heartbeat_s: float = 0.03, stop_after_s: float = 0.15,
                 move_timeout_s: float = 15.0, start_sigma_m: float = 0.02, progress_s: float = 2.0):
        """``physical``: the agents that are robots; ``changed``: set on every pose or outcome taken."""
        for b in physical:
            if b not in agents:
                raise ValueError(f"physical body {b!r} is not an agent of the scene ({', '.join(agents)})")
        self.names = tuple(physical)
        self.world, self.moves, self.agents = world, world.moves, agents
        self.move_timeout_s = move_timeout_s
        self.start_sigma_m = start_sigma_m  # a robot's pose must be this certain before the run starts
        self.progress_s = progress_s  # while it is not, how often the localisation is reported
        self.robots = RobotBodies(service, self.names, changed, heartbeat_s, stop_after_s)
        self.log = service.log

    def watch(self) -> None:
        self.robots.watch()

    async def _until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        return await wait_until(predicate, self.robots.changed, timeout)

    def take_poses(self) -> None:
        """Each robot's latest measured pose into the model."""
        for b in self.names:
            pose = self.robots.measured(b)
            if pose is not None:
                self.world.poses[self.agents.index(b)] = pose

    async def start(self, tick: Callable[[], int], timeout_s: float) -> list[str]:
        """The heartbeat on (``tick()``: the tick it names), then until every robot is localised: the robots not
        localised within ``timeout_s`` (then every robot is stopped), none once their poses are taken."""
        if not self.names:
            return []
        self.robots.start(tick)
        localised = lambda b: self.robots.localised(b, self.start_sigma_m)  # noqa: E731
        every = lambda: all(localised(b) for b in self.names)  # noqa: E731
        end = time.monotonic() + timeout_s
        while not await self._until(every, min(max(0.0, end - time.monotonic()), self.progress_s)):
            if time.monotonic() >= end:
                self.robots.stop(tick(), "robots not localised")
                return [b for b in self.names if not localised(b)]
            self._say_progress(end - time.monotonic())
        placed = {b: tuple(map(float, self.world.initial[self.agents.index(b)])) for b in self.names}
        self.take_poses()
        for b in self.names:
            p = self.robots.poses[b]
            say(f"{b} localised at ({p.pose[0]:+.3f}, {p.pose[1]:+.3f}) m, heading {math.degrees(p.pose[2]):+.1f} deg, "
                f"sigma {1000 * p.position_sigma_m:.0f} mm")
            off = off_placement(p.pose, placed[b])
            if off is not None:
                say(f"{b} starts {100 * off[0]:.1f} cm and {off[1]:.0f} deg from its placement: the run starts from "
                    f"where it is measured ({placement_line(b, placed[b])})")
        return []

    def _say_progress(self, left_s: float) -> None:
        """One line per robot not yet localised: what its gateway measures so far, and the time left."""
        for b in self.names:
            p = self.robots.poses.get(b)
            if p is None:
                say(f"localising {b}: no pose from its gateway yet ({left_s:.0f} s left)")
            elif not self.robots.localised(b, self.start_sigma_m):
                where = "no marker seen yet" if p.source == "none" else (
                    f"at ({p.pose[0]:+.3f}, {p.pose[1]:+.3f}) m, sigma {1000 * p.position_sigma_m:.0f} mm")
                say(f"localising {b}: {where} (needs {1000 * self.start_sigma_m:.0f} mm; markers in view: "
                    f"{list(p.markers) or 'none'}; {left_s:.0f} s left)")

    def stop(self, tick: int, reason: str) -> None:
        if self.names:
            self.robots.stop(tick, reason)

    def warn_scripted(self, tick: int) -> None:
        """A scripted event that would move a robot at ``tick``: the robot does not perform it, say so."""
        names = self.world.scene.names
        for ev in (ev for ev in self.world.events if ev.at == tick and ev.action in ("swap", "reset", "turn")):
            moved = [names[i] for i in ev.entities if names[i] in self.names]
            if moved:
                self.log.warning("scripted %s of %s at tick %d: a robot does not perform it", ev.action, moved, tick)

    async def step(self, moves: dict[str, str], tick: int) -> tuple[TickStart, list[str], list[str]]:
        """The moves of ``tick`` applied, the simulated bodies' first: (the next tick, acted, blocked)."""
        step = self.world.step({a: m for a, m in moves.items() if a not in self.names})
        acted, blocked = list(step.acted), list(step.blocked)
        if self.names:
            r_acted, r_blocked = await self._move_robots(moves, tick)
            acted = [a for a in self.agents if a in acted or a in r_acted]
            blocked = [a for a in self.agents if a in blocked or a in r_blocked]
        return step.next, acted, blocked

    async def _move_robots(self, moves: dict[str, str], tick: int) -> tuple[list[str], list[str]]:
        """Send the robots' moves, wait for their outcomes: (acted, blocked)."""
        acted, blocked, waiting = [], [], []
        for b in self.names:
            if b not in moves:
                continue
            acted.append(b)
            i, m = self.agents.index(b), self.moves.index(moves[b])
            fwd, turn = float(self.moves.forward_m[m]), float(self.moves.turn_rad[m])
            model = self.world.resolve_move(i, m)
            if model.blocked:
                blocked.append(b)  # the model stops it: turn only
                fwd = 0.0
            if fwd == 0.0 and turn == 0.0:
                continue
            self.robots.command(b, tick, fwd, turn, tuple(map(float, model.pose)))
            waiting.append(b)
        outcome = self.robots.outcome
        if waiting and not await self._until(lambda: all(outcome(b) for b in waiting), self.move_timeout_s):
            self.log.warning("no outcome from %s", sorted(b for b in waiting if not outcome(b)))
        for b in waiting:
            out = outcome(b)
            if out is not None:
                self.world.poses[self.agents.index(b)] = out.pose
                if out.status == "failed" and b not in blocked:
                    blocked.append(b)
                if out.status == "failed" and out.reason not in BODY_REASONS:
                    say(f"tick {tick}: {b}'s move was stopped ({out.reason}): the run will not be completed")
            else:
                blocked.append(b)
        self.take_poses()
        return acted, blocked
