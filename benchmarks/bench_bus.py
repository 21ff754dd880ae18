"""Bus overhead of one lockstep tick: world -> perception -> agents -> world.

The world service runs in this process beside an embedded router; the
perception service runs in a second process; agents that answer at once (a
'stay' and a valence on every observation, no planning) run in a third.  The
figure is the world's wait per tick, from publishing the state to holding
every agent's move, over Zenoh on loopback.  Prints the medians last, one JSON
line per agent count (--agents, default 2, 8 and 16).

    .venv/bin/python benchmarks/bench_bus.py [--ticks 200] [--agents 2,8,16]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pcm_lib import topics  # noqa: E402
from pcm_lib.messages import MoveMsg, Observation, ValenceMsg  # noqa: E402
from pcm_lib.scenario import build, draw_layout, load_scenario  # noqa: E402
from services.runtime.base import Service  # noqa: E402
from services.runtime.bus import ZenohBus, zenoh_config  # noqa: E402
from services.runtime.launcher import free_port, open_router  # noqa: E402
from services.world.service import WorldService  # noqa: E402


def scenario_file(n_agents: int, ticks: int, folder: Path) -> Path:
    agents = [f"agent{i + 1}" for i in range(n_agents)]
    names = agents + ["cube1", "cube2"]
    lines = [f'name = "bench{n_agents}"', f"iterations = {ticks}", "hold_iterations = 0", "entities = ["]
    lines += [f'  {{ name = "{a}", kind = "agent", body = "cozmo" }},' for a in agents]
    lines += ['  { name = "cube1", kind = "object", body = "cube" },',
              '  { name = "cube2", kind = "object", body = "cube" },', "]"]
    row = "[" + ", ".join(["0.5"] * len(names)) + "]"
    for a in agents:
        lines += ["[[agents]]", f'name = "{a}"', "prefs = [" + ", ".join([row] * n_agents) + "]"]
    for i, n in enumerate(names):  # a row of bodies 0.2 m apart
        lines += ["[[layout]]", f'entity = "{n}"', f"x_m = [{0.2 * i}, {0.2 * i}]", "y_m = [0.0, 0.0]"]
    path = folder / f"bench{n_agents}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


class EchoAgent(Service):
    """Answers every observation at once: valence 0, move 'stay'."""

    def __init__(self, bus, run_id: str, name: str):
        super().__init__(bus, run_id, name)
        self.on(topics.observation(run_id, name), Observation, self._answer)
        self.announce()

    def _answer(self, key: str, obs: Observation) -> None:
        common = {"run_id": self.run_id, "tick": obs.tick, "sender": self.name, "agent": self.name}
        self.publish(topics.valence(self.run_id, self.name), ValenceMsg.make(**common, valence=0.0))
        self.publish(topics.move(self.run_id, self.name), MoveMsg.make(**common, move="stay"))


async def echo_agents(endpoint: str, run_id: str, n: int, seconds: float) -> None:
    loop = asyncio.get_running_loop()
    buses = [ZenohBus(zenoh_config(connect=endpoint), loop) for _ in range(n)]
    try:
        _ = [EchoAgent(b, run_id, f"agent{i + 1}") for i, b in enumerate(buses)]
        await asyncio.sleep(seconds)
    finally:
        for b in buses:
            b.close()


async def measure(n_agents: int, ticks: int, folder: Path) -> list[float]:
    scenario = scenario_file(n_agents, ticks, folder)
    port = free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    run_id = f"bench{n_agents}"
    spec_args = [str(scenario), "--seed", "0", "--run-id", run_id, "--out", str(folder / run_id)]
    children = [
        subprocess.Popen([sys.executable, "-m", "services.cli", "run", *spec_args, "--service", "perception",
                          "--connect", endpoint], cwd=ROOT),
        subprocess.Popen([sys.executable, __file__, "--echo", endpoint, run_id, str(n_agents)], cwd=ROOT),
    ]
    loop = asyncio.get_running_loop()
    bus = ZenohBus(zenoh_config(connect=endpoint), loop)
    try:
        sc = load_scenario(str(scenario))
        setup = build(sc, "default")
        world = WorldService(bus, run_id, setup, draw_layout(sc, setup.scene, np.random.default_rng(0)), deadline_s=5.0)
        await world.run()
        return [h["wait_s"] * 1e3 for h in world.history[10:]]  # skip the warm-up ticks
    finally:
        bus.close()
        for c in children:
            c.terminate()
            c.wait(10)
        router.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=200)
    ap.add_argument("--agents", default="2,8,16", help="comma-separated agent counts")
    ap.add_argument("--echo", nargs=3, metavar=("ENDPOINT", "RUN", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        endpoint, run_id, n = args.echo
        asyncio.run(echo_agents(endpoint, run_id, int(n), 3600))
        return
    try:
        counts = [int(x) for x in args.agents.split(",")]
    except ValueError:
        ap.error(f"--agents: expected comma-separated integers, got {args.agents!r}")
    if any(c < 1 for c in counts):
        ap.error("--agents: every count must be at least 1")
    if args.ticks <= 10:
        ap.error("--ticks: more than 10 (the first 10 are warm-up)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            ms = asyncio.run(measure(n, args.ticks, Path(tmp)))
            rows.append({"agents": n, "tick_ms_median": round(statistics.median(ms), 3),
                         "tick_ms_p90": round(sorted(ms)[int(0.9 * len(ms))], 3), "ticks": len(ms)})
            print(f"{n} agents: median {rows[-1]['tick_ms_median']} ms per tick over {len(ms)} ticks", flush=True)
    for r in rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
