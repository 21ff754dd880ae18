"""What a run leaves beside its recording: summary.json (per tick, which agent had no decision of its
own and which service was down, and why) and trajectory.json, for every transport alike."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from pcm_lib.trajectory import Trajectory

from .base import write_atomic
from .integrity import RecordCheck, nothing_amiss
from .node import RunSpec
from .recorder import recording_files, recording_info


#: the fields of an incident that void a run's completion: each says what of a tick is not as it happened
VOIDING = ("no_decision", "unrecorded", "mind_unrecorded", "misrecorded", "foreign", "waited_in_vain")


def tick_incidents(traj: Trajectory, iterations: int, humans: tuple[str, ...] = (),
                   spans: list[dict] = (), records: RecordCheck | None = None) -> list[dict]:
    """Per tick with anything amiss: agents without a decision of their own (and why), agents whose
    move the world applied but whose mind's record of the tick (its diagnostics) never came
    (``unrecorded``: the row of such a tick is not the mind's), services down; with ``records`` (the
    run's ``RecordCheck``), the records that disagree with what happened (``RecordCheck.amiss``:
    ``mind_unrecorded``, ``misrecorded``, ``foreign``).

    ``spans``: the outages (service, why, from_tick, to_tick) of the run's processes.
    """
    out = []
    for t in range(iterations):
        tk = traj.ticks.get(t)
        down_now = {sp["service"]: sp["why"] for sp in spans if sp["from_tick"] <= t <= sp["to_tick"]}
        if tk is None or not tk.ended:
            if (tk is not None and tk.poses is not None) or t == 0:
                out.append({"tick": t, "no_decision": {a: "the tick never ended" for a in traj.agents},
                            "unrecorded": [], "timed_out_humans": [], "waited_in_vain": [], "down": down_now,
                            **nothing_amiss()})
            break
        acted = set(tk.acted)
        no_decision = {a: (f"{a} down: {down_now[a]}" if a in down_now else "no move before the deadline")
                       for a in traj.agents if a not in acted and a not in humans}
        timed_out = [a for a in traj.agents if a not in acted and a in humans]
        unrecorded = [a for a in traj.agents if a in acted and a not in humans
                      and not (a in tk.agents and tk.agents[a].diagnosed)]
        amiss = records.amiss(t, tk.acted) if records is not None else nothing_amiss()
        incident = {"tick": t, "no_decision": no_decision, "unrecorded": unrecorded, "timed_out_humans": timed_out,
                    "waited_in_vain": list(tk.down), "down": down_now, **amiss}
        if any(incident[k] for k in VOIDING) or timed_out or down_now:
            out.append(incident)
    return out


def voiding(incidents: list[dict]) -> list[dict]:
    """The incidents (``tick_incidents``) of ticks without every agent's decision of its own, without a
    true record of it by the mind the run names, or without a service the world waited for."""
    return [i for i in incidents if any(i.get(k) for k in VOIDING)]


def undecided_ticks(incidents: list[dict]) -> list[int]:
    """The ticks of ``voiding`` incidents: a completed run has none."""
    return [i["tick"] for i in voiding(incidents)]


def what_amiss(incident: dict) -> str:
    """The first thing amiss with an incident's tick that voids the run, in a few words."""
    for key, why in (("no_decision", None), ("unrecorded", "its diagnostics never came"),
                     ("mind_unrecorded", "its mind record never came"), ("misrecorded", None), ("foreign", None)):
        for agent in incident.get(key, ()):
            return f"{agent}: {why or incident[key][agent]}"
    return f"the world ended it without {', '.join(incident['waited_in_vain'])}"


def shortfall(ticks: int, iterations: int, incidents: list[dict]) -> str:
    """Why a run did not complete, in one line: ticks short; ticks without every agent's decision, a true
    record of it or a service, and what is amiss with the first."""
    bad = voiding(incidents)
    parts = [f"{ticks} of {iterations} ticks"] if ticks != iterations else []
    if bad:
        parts.append(f"{len(bad)} tick{'s' * (len(bad) != 1)} without every agent's decision, a true record of it "
                     f"or a service (first {bad[0]['tick']}, {what_amiss(bad[0])})")
    return "; ".join(parts) or "the world did not finish"


def run_summary(spec: RunSpec, transport: str, iterations: int, ticks: int, completed: bool, incidents: list[dict],
                started: float, *, endpoint: str | None = None, processes: dict | None = None,
                interrupted: bool = False, failure: str | None = None, outages: list[dict] = (),
                rejected_by_schema: dict | None = None, human_pages: dict | None = None,
                recording_errors: list[str] = (), recorded: bool = True) -> dict:
    """summary.json: one layout for every transport (docs/reliability.md, "summary.json").

    ``processes`` defaults to this process alone (``inproc``, ``direct``);
    ``rejected_by_schema``: per service, its rejected messages by schema;
    ``recorded``: the run wrote run.mcap (its files are listed in ``recordings``).
    """
    rejected_by_schema = rejected_by_schema or {}
    return {
        "scenario": spec.scenario, "condition": spec.condition, "seed": spec.seed, "run_id": spec.run_id,
        "transport": transport, "endpoint": endpoint, "clock": spec.clock,
        "processes": processes if processes is not None else {
            "launcher": {"pids": [os.getpid()], "exit_codes": [], "restarts": 0}},
        "ticks_completed": ticks, "iterations": iterations, "completed": completed,
        "interrupted": interrupted, "failure": failure,
        "incidents": incidents, "outages": list(outages),
        "messages_rejected": {name: sum(by.values()) for name, by in rejected_by_schema.items()},
        "human_pages": human_pages or {}, "rejected_by_schema": rejected_by_schema,
        "recordings": recordings_of(spec.out) if recorded else [], "recording_errors": list(recording_errors),
        "wall_time_s": round(time.time() - started, 3),
    }


def recordings_of(out) -> list[dict]:
    """The run's MCAP files present now, in order, as the standard reader reads them back."""
    return [recording_info(f) for f in recording_files(out / "run.mcap")]


def read_summary(out) -> dict | None:
    """The summary.json a run wrote in ``out`` (``write_outputs``); None when there is none, or it is not
    a JSON object (not a run's summary)."""
    try:
        summary = json.loads((Path(out) / "summary.json").read_text())
    except (OSError, ValueError):  # missing or unreadable; not JSON, or not UTF-8 text
        return None
    return summary if isinstance(summary, dict) else None


def write_outputs(out, summary: dict, rows: list[dict]) -> bool:
    """summary.json and trajectory.json atomically; False, with one line, if the disk refuses them."""
    try:
        write_atomic(out / "summary.json", json.dumps(summary, indent=1))
        write_atomic(out / "trajectory.json", json.dumps(rows))
    except OSError as exc:
        print(f"error: cannot write the run's summary in {out}: {exc.strerror or exc}", file=sys.stderr, flush=True)
        return False
    return True

