"""A run in one process: the same services as tasks of this process, over an in-process bus."""

from __future__ import annotations

import asyncio
import sys
import time

from ..agent.human import HumanService
from ..agent.identity import run_minds
from ..agent.service import AgentService
from ..perception.service import PerceptionService
from ..tools.foxglove import foxglove_tap
from ..world.service import WorldService
from .bus import Hub, InProcBus
from .deployment import check_transport
from .integrity import RecordCheck
from .node import Resolved, RunSpec, resolve
from .recorder import McapLog, clear_recording
from .summary import run_summary, tick_incidents, undecided_ticks, write_outputs
from .tick_table import TickTable


def new_recording(spec: RunSpec, setup) -> McapLog:
    """The run's run.mcap, from nothing (a former run's files in its directory are removed)."""
    clear_recording(spec.out)
    mcap = McapLog(spec.out / "run.mcap")
    mcap.derived = foxglove_tap(setup)
    return mcap


async def run_inproc(spec: RunSpec, quiet: bool = False, record: bool = True,
                     scripts: dict[str, list[tuple[str, float]]] | None = None,
                     taps: list | None = None, resolved: Resolved | None = None) -> tuple[int, list[dict]]:
    """The same services as tasks of this process, over an in-process bus.

    ``record=False`` (batch experiments) writes no file at all.  ``scripts``
    puts a scripted person (``HumanService``) in place of the named agents.
    ``taps`` see every message published.  ``resolved``: the spec's setup, initial poses and
    deployment, when the caller has them and has checked them for this transport (``check_transport``);
    else read and checked here.
    """
    if resolved is None:
        resolved = resolve(spec)
        check_transport(resolved.deployment, spec.robots, "inproc")
    setup, initial, _ = resolved
    loop = asyncio.get_running_loop()
    hub = Hub()
    mcap = new_recording(spec, setup) if record else None
    if mcap is not None:
        hub.taps.append(mcap.write)
    scripts = scripts or {}
    table = TickTable(list(setup.scene.names[: setup.scene.n_agents]), quiet, tuple(scripts))
    hub.taps.append(table.feed)
    records = RecordCheck(run_minds(setup, initial, spec.seed, spec.planner, tuple(scripts)))
    hub.taps.append(records.feed)
    hub.taps.extend(taps or [])
    buses = []

    def bus() -> InProcBus:
        buses.append(InProcBus(hub, loop))
        return buses[-1]

    started = time.time()
    world = WorldService(bus(), spec.run_id, setup, initial, spec.clock, spec.deadline_s, spec.period_s)
    services = [PerceptionService(bus(), spec.run_id, setup)] + [
        HumanService(bus(), spec.run_id, setup, a, initial, spec.clock, spec.deadline_s, script=scripts[a])
        if a in scripts else AgentService(bus(), spec.run_id, setup, a, initial, spec.seed, None, planner=spec.planner)
        for a in setup.scene.names[: setup.scene.n_agents]
    ]
    try:
        tasks = [asyncio.ensure_future(sv.run()) for sv in services]
        await asyncio.sleep(0)
        await world.run()
        ticks = world.ticks_done
        await asyncio.wait_for(asyncio.gather(*tasks), 10.0)
    finally:
        for sv in [world, *services]:
            sv.close()
        for b in buses:
            b.close()
        if mcap is not None:
            mcap.close()
    table.finish()
    # a scripted person always acts; an agent without its move at a tick (real time: late) voids completion
    incidents = tick_incidents(table.trajectory, setup.iterations, tuple(scripts), records=records)
    completed = ticks == setup.iterations and not undecided_ticks(incidents)
    if not record:
        return (0 if completed else 1), table.rows
    errors = [mcap.error] if mcap.error else []
    for why in errors:
        print(f"error: recording failed: {why}", file=sys.stderr, flush=True)
    completed = completed and not errors
    summary = run_summary(spec, "inproc", setup.iterations, ticks, completed, incidents, started,
                          rejected_by_schema={sv.name: dict(sv.rejected) for sv in [world, *services]},
                          recording_errors=errors)
    if not write_outputs(spec.out, summary, table.rows):
        completed = False
    return (0 if completed else 1), table.rows

