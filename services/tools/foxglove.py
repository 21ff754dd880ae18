"""Foxglove's view of a run: our messages -> Foxglove's well-known messages, JSON-encoded.

A recording carries, beside our own channels, channels that Foxglove renders
and plots without configuration (docs/foxglove.md):

    /pcm/scene            foxglove.SceneUpdate      the floor, every body in its true pose (a box
                                                    body as a cube primitive, another mesh as its
                                                    triangle list),
                                                    each agent's field of view as a frustum
                                                    (line list) coloured by its valence
    /pcm/tf               foxglove.FrameTransforms  world -> each entity's frame
    /pcm/metrics/<agent>  pcm.AgentMetrics          the agent's FE, valence, AA and JA: plain
                                                    numbers for the Plot panel

Scene and transforms are derived from each ``WorldState``, the metrics from
each agent's ``Diagnostics`` and the poses of the same tick.  The Foxglove
schemas are the published JSON Schemas (npm ``@foxglove/schemas``, installed
by ``scripts/foxglove_schemas.sh``), embedded verbatim in the recording.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import tarfile
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pcm_lib.messages import Diagnostics, MessageError, ValenceMsg, WorldState
from pcm_lib.metrics import aa_look, aa_move, joint_attention
from pcm_lib.scenario import Setup

log = logging.getLogger("pcm.foxglove")

SCENE_TOPIC = "/pcm/scene"
TF_TOPIC = "/pcm/tf"
WORLD_FRAME = "world"
FLOOR_MARGIN_M = 0.25  # the floor: the initial layout's bounding box and this margin around it

# one colour per body, by entity index (agents first); the frustum's colour is the valence's
PALETTE = ((0.20, 0.45, 0.90), (0.95, 0.55, 0.10), (0.15, 0.70, 0.35), (0.80, 0.20, 0.60),
           (0.55, 0.40, 0.25), (0.35, 0.75, 0.85))


def metrics_topic(agent: str) -> str:
    return f"/pcm/metrics/{agent}"


class SchemasMissing(RuntimeError):
    """Foxglove's JSON Schemas are not installed."""


def schemas_archive() -> Path:
    """The @foxglove/schemas tarball: $PCM_FOXGLOVE_SCHEMAS, else the one in the environment."""
    env = os.environ.get("PCM_FOXGLOVE_SCHEMAS")
    if env:
        if not Path(env).is_file():
            raise SchemasMissing(f"PCM_FOXGLOVE_SCHEMAS: no such file {env!r}")
        return Path(env)
    found = sorted((Path(sys.prefix) / "share" / "foxglove-schemas").glob("foxglove-schemas-*.tgz"))
    if not found:
        raise SchemasMissing("Foxglove's JSON schemas are not installed: run scripts/foxglove_schemas.sh (needs npm)")
    return found[-1]


@lru_cache(maxsize=4)
def _published(archive: str) -> dict[str, dict]:
    with tarfile.open(archive) as tar:
        member = tar.extractfile("package/dist/jsonschema/index.js")
        if member is None:
            raise SchemasMissing(f"{archive}: no package/dist/jsonschema/index.js")
        src = member.read().decode()
    # the module is generated: one `exports.Name = {JSON};` per schema
    found = re.findall(r"^exports\.(\w+) = (\{.*?^\});$", src, re.S | re.M)
    out = {}
    for _, body in found:
        schema = json.loads(body)
        out[schema["title"]] = schema
    if "foxglove.SceneUpdate" not in out or "foxglove.FrameTransforms" not in out:
        raise SchemasMissing(f"{archive}: no foxglove.SceneUpdate / foxglove.FrameTransforms schema")
    return out


def published_schemas() -> dict[str, dict]:
    """Foxglove's published JSON Schema of each well-known message, by schema name (foxglove.X)."""
    return _published(str(schemas_archive()))


class AgentMetrics(BaseModel):
    """One agent at one tick, as plain numbers: what Foxglove's Plot panel graphs."""

    model_config = ConfigDict(extra="allow")
    tick: int
    iteration: int = Field(description="tick + 1, as the paper counts")
    fe: float = Field(description="C_s of the current state")
    plan_fe: float
    valence: float
    e_pos: float
    e_neg: float
    # plus aa_move_<target>, aa_look_<target> and ja_<target> (two-agent scenes) per target


def metrics_schema(setup: Setup) -> dict:
    """pcm.AgentMetrics with this run's target fields named."""
    schema = AgentMetrics.model_json_schema()
    schema["title"] = "pcm.AgentMetrics"
    for t in (setup.scene.names[i] for i in setup.targets):
        keys = [f"aa_move_{t}", f"aa_look_{t}"] + ([f"ja_{t}"] if setup.scene.n_agents == 2 else [])
        for k in keys:
            schema["properties"][k] = {"type": "number", "title": k}
            schema["required"].append(k)
    return schema


# --- Foxglove's value types --------------------------------------------------------------

def stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def planar_pose(x: float, y: float, theta: float, z: float = 0.0) -> dict:
    """A pose on the floor: position and the quaternion of a turn by theta about z."""
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def colour(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def valence_colour(v: float) -> dict:
    """Green for positive valence, red for negative, grey at 0 (linear in between)."""
    v = float(np.clip(v, -1.0, 1.0))
    grey = np.array([0.6, 0.6, 0.6])
    end = np.array([0.1, 0.85, 0.2]) if v >= 0 else np.array([0.9, 0.1, 0.1])
    return colour(*(grey + abs(v) * (end - grey)))


def entity(ident: str, ns: int, tick: int | None = None, frame: str = WORLD_FRAME, **primitives) -> dict:
    """A SceneEntity with every primitive list present (the schema requires them all)."""
    meta = [] if tick is None else [{"key": "tick", "value": str(tick)}]
    e = {"timestamp": stamp(ns), "frame_id": frame, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": meta}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[kind] = primitives.get(kind, [])
    return e


#: the frustum's LINE_LIST over its 5 points (apex, then the far corners): 4 edges, the far rectangle
FRUSTUM_INDICES = [0, 1, 0, 2, 0, 3, 0, 4, 1, 2, 2, 3, 3, 4, 4, 1]


def frustum_points(half_h: float, half_v: float, depth: float, eye: float) -> list[dict]:
    """The apex (the eye) and the 4 far corners of a view frustum in the viewer's frame (x ahead, z up)."""
    w, h = depth * math.tan(half_h), depth * math.tan(half_v)
    pts = [(0.0, 0.0, eye), (depth, w, eye + h), (depth, -w, eye + h), (depth, -w, eye - h), (depth, w, eye - h)]
    return [{"x": p[0], "y": p[1], "z": p[2]} for p in pts]


def box_extents(body) -> np.ndarray | None:
    """The box's (length, width, height) if the body's mesh is its own bounding box, else None."""
    v = body.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    corner = np.isclose(v, lo, atol=1e-12) | np.isclose(v, hi, atol=1e-12)
    if len(np.unique(v.round(12), axis=0)) != 8 or not corner.all() or body.volume_m3 < 0.999 * np.prod(hi - lo):
        return None
    return hi - lo


class FoxgloveScene:
    """Derives the Foxglove messages of one run from its messages (pure: no I/O)."""

    def __init__(self, setup: Setup):
        self.setup = setup
        sc = setup.scene
        self.names = sc.names
        self.agents = sc.names[: sc.n_agents]
        p = sc.params
        # the frustum is drawn to the depth of field 1/c (the represented field reaches far_units)
        self.frustum = frustum_points(p.half_fov_h, p.half_fov_v, p.depth_of_field * p.unit_m, p.eye_height_m)
        # a box body is a cube primitive; any other mesh its triangle list
        self.boxes = [box_extents(b) for b in sc.bodies]
        self.centres = [(b.vertices.min(axis=0) + b.vertices.max(axis=0)) / 2 for b in sc.bodies]
        self.triangles = [[{"x": float(v[0]), "y": float(v[1]), "z": float(v[2])} for v in b.triangles.reshape(-1, 3)]
                          if box is None else None for b, box in zip(sc.bodies, self.boxes)]
        self.valence = {a: 0.0 for a in self.agents}  # Table 2: v^0 = 0
        self.states: dict[int, dict[str, tuple]] = {}
        self.pending: dict[int, list[Diagnostics]] = {}
        self.floor: dict | None = None

    # -- the scene -----------------------------------------------------------------
    def _floor(self, poses: dict[str, tuple], ns: int) -> dict:
        xy = np.array([p[:2] for p in poses.values()], dtype=float)
        lo, hi = xy.min(axis=0) - FLOOR_MARGIN_M, xy.max(axis=0) + FLOOR_MARGIN_M
        c = (lo + hi) / 2
        cube = {"pose": planar_pose(c[0], c[1], 0.0, -0.0005), "size": {"x": float(hi[0] - lo[0]),
                "y": float(hi[1] - lo[1]), "z": 0.001}, "color": colour(0.85, 0.85, 0.82)}
        return entity("floor", ns, cubes=[cube])

    def scene_update(self, st: WorldState, ns: int) -> dict:
        if self.floor is None:
            self.floor = self._floor(st.poses, ns)
        ents = [self.floor]
        for i, name in enumerate(self.names):
            if name not in st.poses:
                continue
            x, y, th = st.poses[name]
            rgba = colour(*PALETTE[i % len(PALETTE)])
            if self.boxes[i] is not None:  # the box's centre, carried by the pose
                cx, cy, cz = self.centres[i]
                c, s_ = math.cos(th), math.sin(th)
                size = {"x": float(self.boxes[i][0]), "y": float(self.boxes[i][1]), "z": float(self.boxes[i][2])}
                cube = {"pose": planar_pose(x + c * cx - s_ * cy, y + s_ * cx + c * cy, th, cz), "size": size,
                        "color": rgba}
                ents.append(entity(f"body/{name}", ns, st.tick, cubes=[cube]))
            else:
                tri = {"pose": planar_pose(x, y, th), "points": self.triangles[i], "color": rgba, "colors": [],
                       "indices": []}
                ents.append(entity(f"body/{name}", ns, st.tick, triangles=[tri]))
        for a in self.agents:
            if a not in st.poses:
                continue
            x, y, th = st.poses[a]
            line = {"type": 2, "pose": planar_pose(x, y, th), "thickness": 0.004, "scale_invariant": False,
                    "points": self.frustum, "color": valence_colour(self.valence[a]), "colors": [],
                    "indices": FRUSTUM_INDICES}
            ents.append(entity(f"fov/{a}", ns, st.tick, lines=[line]))
        return {"deletions": [], "entities": ents}

    def transforms(self, st: WorldState, ns: int) -> dict:
        tfs = []
        for name in self.names:
            if name not in st.poses:
                continue
            p = planar_pose(*st.poses[name])
            tfs.append({"timestamp": stamp(ns), "parent_frame_id": WORLD_FRAME, "child_frame_id": name,
                        "translation": p["position"], "rotation": p["orientation"]})
        return {"transforms": tfs}

    # -- the metrics ---------------------------------------------------------------------
    def metrics(self, d: Diagnostics) -> dict:
        poses = self.states[d.tick]
        s = self.names.index(d.agent)
        own = np.array(poses[d.agent], dtype=float)
        other = self.agents[1 - s] if len(self.agents) == 2 else None
        out = {"tick": d.tick, "iteration": d.tick + 1, "fe": d.fe, "plan_fe": d.plan_fe, "valence": d.valence,
               "e_pos": d.e_pos, "e_neg": d.e_neg}
        for t in (self.names[i] for i in self.setup.targets):
            c = np.array(poses[t], dtype=float)
            out[f"aa_move_{t}"] = float(aa_move(own, c))
            out[f"aa_look_{t}"] = float(aa_look(own, c))
            if other is not None:
                out[f"ja_{t}"] = float(joint_attention(own, np.array(poses[other], dtype=float), c))
        return out

    # -- one message in, Foxglove messages out ------------------------------------------------
    def derive(self, key: str, payload: bytes, ns: int) -> list[tuple[str, str, dict]]:
        """(topic, schema name, message) of every Foxglove message one of our messages gives."""
        try:
            if key.endswith("/world/state"):
                st = WorldState.decode(payload)
                if st.sender != "world":
                    return []
                self.states[st.tick] = dict(st.poses)
                out = [(SCENE_TOPIC, "foxglove.SceneUpdate", self.scene_update(st, ns)),
                       (TF_TOPIC, "foxglove.FrameTransforms", self.transforms(st, ns))]
                for d in self.pending.pop(st.tick, []):
                    out.append((metrics_topic(d.agent), "pcm.AgentMetrics", self.metrics(d)))
                return out
            if key.endswith("/valence"):
                v = ValenceMsg.decode(payload)
                if v.agent == v.sender and v.agent in self.valence:
                    self.valence[v.agent] = v.valence
                return []
            if key.endswith("/diagnostics"):
                d = Diagnostics.decode(payload)
                if d.agent != d.sender or d.agent not in self.agents:
                    return []
                if d.tick not in self.states:
                    self.pending.setdefault(d.tick, []).append(d)
                    return []
                return [(metrics_topic(d.agent), "pcm.AgentMetrics", self.metrics(d))]
        except MessageError:
            return []
        return []


class FoxgloveTap:
    """Writes the derived Foxglove channels into a recording's MCAP writer (``McapLog.derived``)."""

    def __init__(self, setup: Setup, schemas: dict[str, dict]):
        self.scene = FoxgloveScene(setup)
        self.schemas = {**schemas, "pcm.AgentMetrics": metrics_schema(setup)}
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.failures = 0

    def __call__(self, writer, key: str, payload: bytes, log_time_ns: int) -> None:
        try:
            derived = self.scene.derive(key, payload, log_time_ns)
        except Exception:  # the message itself is recorded already; its Foxglove view is not worth a crash
            self.failures += 1
            log.warning("no Foxglove messages from %s", key, exc_info=self.failures == 1)
            return
        for topic, name, msg in derived:
            if topic not in self._channels:
                if name not in self._schema_ids:
                    data = json.dumps(self.schemas[name]).encode()
                    self._schema_ids[name] = writer.register_schema(name, "jsonschema", data)
                self._channels[topic] = writer.register_channel(topic, "json", self._schema_ids[name])
            self._seq += 1
            data = json.dumps(msg, separators=(",", ":")).encode()
            writer.add_message(self._channels[topic], log_time_ns, data, log_time_ns, self._seq)


def foxglove_tap(setup: Setup) -> Callable | None:
    """The tap for a recording of this run, or None (and a warning) without Foxglove's schemas."""
    try:
        return FoxgloveTap(setup, published_schemas())
    except SchemasMissing as exc:
        log.warning("%s", exc)
        return None
