"""Foxglove's channels in a recording: read back with the mcap package, each message valid
against Foxglove's published JSON Schema, the scene where trajectory.json says things were."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

from pcm_lib.scenario import builtin_path
from services.science.experiment import metric_rows
from services.tools.foxglove import published_schemas, valence_colour
from services.tools.inspection import load_ticks
from services.runtime.inproc import run_inproc
from services.runtime.launcher import Launcher
from services.runtime.node import RunSpec

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"


def short_scenario(tmp_path: Path, name: str, iterations: int) -> str:
    text = builtin_path(name).read_text().replace("iterations = 70", f"iterations = {iterations}", 1)
    path = tmp_path / f"{name}-{iterations}.toml"
    path.write_text(text)
    return str(path)


def read_mcap(path: Path) -> tuple[dict, list]:
    """Schemas by name and (topic, schema name, encoding, log time, data) of every message.

    The summary-based reader first; a recording whose footer is missing is read
    with the mcap package's stream reader up to where its records end.
    """
    schemas, msgs = {}, []

    def take(it):
        for schema, channel, m in it:
            if schema is not None:
                schemas[schema.name] = schema
            msgs.append((channel.topic, schema.name if schema else None, channel.message_encoding, m.log_time, m.data))

    with open(path, "rb") as f:
        try:
            take(make_reader(f).iter_messages(log_time_order=False))
            return schemas, msgs
        except (McapError, EOFError):
            schemas.clear(), msgs.clear()
    with open(path, "rb") as f:
        try:
            take(NonSeekingReader(f).iter_messages(log_time_order=False))
        except McapError:  # EndOfFile where the footer should be
            pass
    return schemas, msgs


def yaw(q: dict) -> float:
    assert q["x"] == 0 and q["y"] == 0
    return 2 * math.atan2(q["z"], q["w"])


def same_angle(a: float, b: float) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


def check_recording(out: Path, n_ticks: int) -> dict:
    schemas, msgs = read_mcap(out / "run.mcap")
    rows = json.loads((out / "trajectory.json").read_text())
    assert len(rows) == n_ticks
    published = published_schemas()
    fox = [m for m in msgs if m[1] is not None and (m[1].startswith("foxglove.") or m[1] == "pcm.AgentMetrics")]
    by_topic: dict[str, list] = {}
    for topic, name, enc, t, data in fox:
        assert enc == "json"
        assert schemas[name].encoding == "jsonschema"
        embedded = json.loads(schemas[name].data)
        if name.startswith("foxglove."):
            assert embedded == published[name]  # the published schema, verbatim
        msg = json.loads(data)
        jsonschema.validate(msg, embedded)
        if name.startswith("foxglove."):
            jsonschema.validate(msg, published[name])
        by_topic.setdefault(topic, []).append((name, t, msg))
    assert {"/pcm/scene", "/pcm/tf", "/pcm/metrics/agent1", "/pcm/metrics/agent2"} <= set(by_topic)
    assert {by_topic["/pcm/scene"][0][0], by_topic["/pcm/tf"][0][0]} == {"foxglove.SceneUpdate",
                                                                          "foxglove.FrameTransforms"}
    # one scene per world state (the last is the final 'done' state): poses as trajectory.json has them
    scenes = by_topic["/pcm/scene"]
    assert len(scenes) == n_ticks + 1
    seen_ticks = set()
    for _, _, sc in scenes:
        ents = {e["id"]: e for e in sc["entities"]}
        assert "floor" in ents and ents["floor"]["cubes"]
        body = [e for i, e in ents.items() if i.startswith("body/")]
        tick = int(body[0]["metadata"][0]["value"])
        seen_ticks.add(tick)
        if tick >= n_ticks:
            continue
        row = rows[tick]
        assert len(body) == len(row["entities"])
        for e in body:
            name = e["id"].split("/", 1)[1]
            cube = e["cubes"][0]  # the built-in bodies are boxes: a cube primitive centred on the pose
            pose = cube["pose"]
            x, y, th = row["entities"][name]
            assert pose["position"]["x"] == pytest.approx(x, abs=1e-12)
            assert pose["position"]["y"] == pytest.approx(y, abs=1e-12)
            assert pose["position"]["z"] == pytest.approx(cube["size"]["z"] / 2)  # resting on the floor
            assert same_angle(yaw(pose["orientation"]), th)
            size = sorted(cube["size"].values())
            assert size == pytest.approx([0.06, 0.07, 0.10] if name.startswith("agent") else [0.044] * 3)
        for a in ("agent1", "agent2"):
            fov = ents[f"fov/{a}"]["lines"][0]
            assert fov["type"] == 2 and len(fov["points"]) == 5  # LINE_LIST: 4 edges and the far rectangle
            assert len(fov["indices"]) == 16
            got = fov["pose"]["position"]
            assert (got["x"], got["y"]) == pytest.approx((row["entities"][a][0], row["entities"][a][1]), abs=1e-12)
            assert same_angle(yaw(fov["pose"]["orientation"]), row["entities"][a][2])
            # coloured by the valence the agent expressed last (0 before it first spoke)
            v = rows[tick - 1][a]["valence"] if tick > 0 else 0.0
            assert fov["color"] == pytest.approx(valence_colour(v))
    assert seen_ticks == set(range(n_ticks + 1))
    for k, (_, _, tf) in enumerate(by_topic["/pcm/tf"][:n_ticks]):
        row = rows[k]
        got = {t["child_frame_id"]: t for t in tf["transforms"]}
        assert set(got) == set(row["entities"]) and {t["parent_frame_id"] for t in tf["transforms"]} == {"world"}
        for name, (x, y, th) in row["entities"].items():
            assert got[name]["translation"]["x"] == pytest.approx(x, abs=1e-12)
            assert same_angle(yaw(got[name]["rotation"]), th)
    # the metrics: FE and valence as the agent reported them, AA and JA as the experiment computes them
    m1 = [m for _, _, m in by_topic["/pcm/metrics/agent1"]]
    assert [m["tick"] for m in m1] == list(range(n_ticks))
    expected = metric_rows("s", "c", 0, ["cube1", "cube2"], rows)
    for m, exp, row in zip(m1, expected, rows):
        assert m["fe"] == row["agent1"]["fe"] and m["valence"] == row["agent1"]["valence"]
        got = [m[f"{k}_{t}"] for t in ("cube1", "cube2") for k in ("aa_move", "aa_look", "ja")]
        np.testing.assert_allclose(got, exp[6:12], rtol=0, atol=1e-12)
    return by_topic


def test_inproc_recording_carries_valid_foxglove_channels(tmp_path):
    scenario = short_scenario(tmp_path, "situation1", 8)
    spec = RunSpec(scenario, "dp3", 2, "fox2", tmp_path / "run")
    rc, _ = asyncio.run(run_inproc(spec, quiet=True))
    assert rc == 0
    by_topic = check_recording(spec.out, 8)
    # the validation is a real check: a message missing a required field fails it
    bad = json.loads(json.dumps(by_topic["/pcm/scene"][0][2]))
    del bad["entities"][1]["frame_id"]
    with pytest.raises(jsonschema.ValidationError, match="frame_id"):
        jsonschema.validate(bad, published_schemas()["foxglove.SceneUpdate"])
    # our own tools still read the recording
    agents, ticks = load_ticks(spec.out / "run.mcap")
    assert agents == ["agent1", "agent2"] and len(ticks) == 8


def test_zenoh_recording_carries_valid_foxglove_channels(tmp_path):
    scenario = short_scenario(tmp_path, "situation4", 6)
    spec = RunSpec(scenario, "fb", 3, "fox3", tmp_path / "run")
    assert asyncio.run(Launcher(spec, quiet=True).run()) == 0
    check_recording(spec.out, 6)


def test_layout_names_the_recording_channels_and_fields(tmp_path):
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    kinds = {k.split("!")[0] for k in panels}
    assert {"3D", "Plot", "RawMessages"} <= kinds
    three = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three["topics"]["/pcm/scene"]["visible"] and three["followTf"] == "world"
    fields = set()
    for k, v in panels.items():
        if k.startswith("Plot!"):
            for p in v["paths"]:
                topic, _, field = p["value"].partition(".")
                assert topic in ("/pcm/metrics/agent1", "/pcm/metrics/agent2")
                fields.add(field)
    assert {"fe", "valence"} <= fields

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_without_foxglove_schemas_the_recording_is_made_all_the_same(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("PCM_FOXGLOVE_SCHEMAS", str(tmp_path / "missing.tgz"))
    scenario = short_scenario(tmp_path, "situation1", 3)
    spec = RunSpec(scenario, "dp1", 0, "nofox", tmp_path / "run")
    rc, rows = asyncio.run(run_inproc(spec, quiet=True))
    assert rc == 0 and "PCM_FOXGLOVE_SCHEMAS: no such file" in caplog.text
    _, msgs = read_mcap(spec.out / "run.mcap")
    assert not [m for m in msgs if not m[0].startswith("pcm/")]
    agents, ticks = load_ticks(spec.out / "run.mcap")
    assert len(ticks) == 3 and [ticks[t]["poses"] for t in range(3)] == [r["entities"] for r in rows]


def test_a_mesh_body_is_drawn_as_its_triangles(tmp_path):
    import trimesh

    from pcm_lib.messages import WorldState
    from pcm_lib.scenario import build, load_scenario
    from services.tools.foxglove import FoxgloveScene

    mesh = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1, radius=0.03).export(mesh)
    text = builtin_path("situation1").read_text().replace(
        '{ name = "cube2", kind = "object", body = "cube" }', f'{{ name = "cube2", kind = "object", mesh = "{mesh}" }}')
    assert str(mesh) in text
    path = tmp_path / "ball.toml"
    path.write_text(text)
    setup = build(load_scenario(path), "dp1")
    scene = FoxgloveScene(setup)
    poses = {"agent1": (0.0, 0.0, 0.3), "agent2": (0.5, 0.5, 0.0), "cube1": (0.3, 0.0, 0.0), "cube2": (0.1, 0.2, 1.0)}
    st = WorldState.make(run_id="r", tick=0, sender="world", poses=poses)
    out = scene.derive("pcm/r/world/state", st.encode(), 1_500_000_000)
    (topic, name, update), (_, _, tf) = out
    jsonschema.validate(update, published_schemas()[name])
    ents = {e["id"]: e for e in update["entities"]}
    ball = ents["body/cube2"]
    assert not ball["cubes"] and len(ball["triangles"][0]["points"]) == 3 * len(setup.scene.bodies[3].faces)
    assert ball["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert ents["body/cube1"]["cubes"] and not ents["body/cube1"]["triangles"]
