"""Bus overhead of one lockstep tick: world -> perception -> agents -> world; and the cost of pcm.Mind.

The world service runs in this process beside an embedded router; the
perception service runs in a second process; agents that answer at once (a
'stay' and a valence on every observation, no planning) run in a third.  The
figure is the world's wait per tick, from publishing the state to holding
every agent's move, over Zenoh on loopback.  Prints the medians last, one JSON
line per agent count (--agents, default 2, 8 and 16).

The pcm.Mind message (what an agent imagined, each tick) is measured twice,
with and without it, in this same process: its compute (``mind.imagination``
and the encoding, against the tick's decisions) over a run of situation 4 'fb'
on the pure loop, with its bytes per run (raw, and in an MCAP file beside the
diagnostics); and its bus cost, the world's wait per tick with the echo agents
also publishing a recorded Mind payload each tick (--mind-agents, default 2),
the two variants alternating.  Both only with --mind; their JSON lines come
before the per-agent-count lines.

    .venv/bin/python benchmarks/bench_bus.py [--ticks 200] [--agents 2,8,16] [--mind [--mind-agents 2]]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pcm_lib import simulation, topics  # noqa: E402
from pcm_lib.messages import Diagnostics, MindMsg, MoveMsg, Observation, ValenceMsg  # noqa: E402
from pcm_lib.mind import imagination  # noqa: E402
from pcm_lib.scenario import build, draw_layout, load_scenario  # noqa: E402
from services.runtime.base import Service  # noqa: E402
from services.runtime.bus import ZenohBus, zenoh_config  # noqa: E402
from services.runtime.bus import open_router  # noqa: E402
from services.runtime.procs import free_port  # noqa: E402
from services.runtime.recorder import McapLog  # noqa: E402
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
    """Answers every observation at once: valence 0, move 'stay' (then ``mind``, a payload, if given)."""

    def __init__(self, bus, run_id: str, name: str, mind: bytes | None = None):
        super().__init__(bus, run_id, name)
        self.mind = mind
        self.on(topics.observation(run_id, name), Observation, self._answer)
        self.announce()

    def _answer(self, key: str, obs: Observation) -> None:
        common = {"run_id": self.run_id, "tick": obs.tick, "sender": self.name, "agent": self.name}
        self.publish(topics.valence(self.run_id, self.name), ValenceMsg.make(**common, valence=0.0))
        self.publish(topics.move(self.run_id, self.name), MoveMsg.make(**common, move="stay"))
        if self.mind is not None:
            self.bus.publish(topics.mind(self.run_id, self.name), self.mind)


async def echo_agents(endpoint: str, run_id: str, n: int, seconds: float, mind: Path | None = None) -> None:
    loop = asyncio.get_running_loop()
    buses = [ZenohBus(zenoh_config(connect=endpoint), loop) for _ in range(n)]
    payload = mind.read_bytes() if mind is not None else None
    try:
        _ = [EchoAgent(b, run_id, f"agent{i + 1}", payload) for i, b in enumerate(buses)]
        await asyncio.sleep(seconds)
    finally:
        for b in buses:
            b.close()


def mind_compute(folder: Path) -> tuple[dict, bytes]:
    """pcm.Mind's compute and bytes over one run of situation 4 'fb' (seed 0) on the pure loop.

    Per tick: the decisions of both agents (everything ``simulation.run`` does
    between two ticks) against building both Mind messages (``imagination``,
    ``MindMsg.make``, ``encode``) from the same minds.  Bytes: the payloads'
    sum, and two MCAP files of the run's diagnostics, without and with the
    Mind messages.  Returns the figures and the largest Mind payload.
    """
    sc = load_scenario("situation4")
    setup = build(sc, "fb")
    initial = draw_layout(sc, setup.scene, np.random.default_rng(0))
    minds = simulation.make_minds(setup, initial, 0)
    decide, imagine, sizes, diags, payloads = [], [], [], [], []
    last = [time.perf_counter()]

    def on_tick(rec) -> None:
        decide.append(time.perf_counter() - last[0])
        spent = 0.0
        for mind, d in zip(minds, rec.decisions):
            name = mind.spec.name
            common = {"run_id": "bench", "tick": rec.tick, "sender": name, "agent": name}
            t0 = time.perf_counter()
            payload = MindMsg.make(**common, **imagination(mind, d)).encode()
            spent += time.perf_counter() - t0
            sizes.append(len(payload))
            payloads.append((topics.mind("bench", name), payload))
            diags.append((topics.diagnostics("bench", name), Diagnostics.make(
                **common, fe=d.fe, plan_fe=d.plan_fe, valence=d.valence, e_pos=d.e_pos, e_neg=d.e_neg,
                move=d.move_name, mu=d.mu.tolist(), sigma=d.sigma.tolist(), prefs=d.prefs.tolist(), believed={},
                heard={}).encode()))
        imagine.append(spent)
        last[0] = time.perf_counter()

    simulation.run(setup, initial, 0, minds=minds, on_tick=on_tick)
    files = {}
    for label, msgs in (("without", diags), ("with", [m for pair in zip(diags, payloads) for m in pair])):
        path = folder / f"mind-{label}.mcap"
        log = McapLog(path)
        for i, (key, payload) in enumerate(msgs):
            log.write(key, payload, log_time_ns=i)
        log.close()
        files[label] = path.stat().st_size
    planned = [i for i, t in enumerate(imagine) if t > 0]
    row = {"mind": "compute", "scenario": "situation4", "condition": "fb", "ticks": len(decide),
           "decisions_ms_median": round(statistics.median(decide) * 1e3, 3),
           "mind_ms_median": round(statistics.median(imagine) * 1e3, 3),
           "mind_share_median": round(statistics.median(imagine[i] / decide[i] for i in planned), 4),
           "mind_bytes_median": int(statistics.median(sizes)), "mind_bytes_max": max(sizes),
           "mind_bytes_per_run": sum(sizes), "mcap_bytes_diagnostics": files["without"],
           "mcap_bytes_diagnostics_and_mind": files["with"]}
    return row, max((p for _, p in payloads), key=len)


async def measure(n_agents: int, ticks: int, folder: Path, mind: Path | None = None, tag: str = "") -> list[float]:
    scenario = scenario_file(n_agents, ticks, folder)
    port = free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    run_id = f"bench{n_agents}{tag}"
    spec_args = [str(scenario), "--seed", "0", "--run-id", run_id, "--out", str(folder / run_id)]
    children = [
        subprocess.Popen([sys.executable, "-m", "services.cli", "run", *spec_args, "--service", "perception",
                          "--connect", endpoint], cwd=ROOT),
        subprocess.Popen([sys.executable, __file__, "--echo", endpoint, run_id, str(n_agents)]
                         + (["--echo-mind", str(mind)] if mind is not None else []), cwd=ROOT),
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
    ap.add_argument("--mind-agents", default="2", help="agent counts of the bus cost of pcm.Mind")
    ap.add_argument("--mind", action="store_true", help="also measure pcm.Mind, with and without it")
    ap.add_argument("--echo", nargs=3, metavar=("ENDPOINT", "RUN", "N"), help=argparse.SUPPRESS)
    ap.add_argument("--echo-mind", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        endpoint, run_id, n = args.echo
        asyncio.run(echo_agents(endpoint, run_id, int(n), 3600, args.echo_mind))
        return
    counts, mind_counts = [], []
    for flag, text, into in (("--agents", args.agents, counts), ("--mind-agents", args.mind_agents, mind_counts)):
        try:
            into += [int(x) for x in text.split(",") if x.strip()]
        except ValueError:
            ap.error(f"{flag}: expected comma-separated integers, got {text!r}")
        if any(c < 1 for c in into):
            ap.error(f"{flag}: every count must be at least 1")
    if args.ticks <= 10:
        ap.error("--ticks: more than 10 (the first 10 are warm-up)")
    rows, mind_rows = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            ms = asyncio.run(measure(n, args.ticks, Path(tmp)))
            rows.append({"agents": n, "tick_ms_median": round(statistics.median(ms), 3),
                         "tick_ms_p90": round(sorted(ms)[int(0.9 * len(ms))], 3), "ticks": len(ms)})
            print(f"{n} agents: median {rows[-1]['tick_ms_median']} ms per tick over {len(ms)} ticks", flush=True)
        if args.mind:
            row, payload = mind_compute(Path(tmp))
            mind_rows.append(row)
            print(f"pcm.Mind: {row['mind_ms_median']} ms per tick beside {row['decisions_ms_median']} ms of decisions, "
                  f"{row['mind_bytes_per_run']} bytes per run", flush=True)
            sample = Path(tmp) / "mind.json"
            sample.write_bytes(payload)
            for n in mind_counts:
                ms = {"without": [], "with": []}
                for i in range(2):  # alternating, so that a change of the machine's load hits both
                    ms["without"] += asyncio.run(measure(n, args.ticks, Path(tmp), tag=f"-plain{i}"))
                    ms["with"] += asyncio.run(measure(n, args.ticks, Path(tmp), sample, tag=f"-mind{i}"))
                mind_rows.append({"mind": "bus", "agents": n, "mind_bytes": len(payload), "ticks": len(ms["with"]),
                                  "tick_ms_median_without": round(statistics.median(ms["without"]), 3),
                                  "tick_ms_median_with": round(statistics.median(ms["with"]), 3)})
                print(f"{n} agents: median {mind_rows[-1]['tick_ms_median_without']} ms per tick without pcm.Mind, "
                      f"{mind_rows[-1]['tick_ms_median_with']} ms with", flush=True)
    for r in mind_rows + rows:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
