"""What the pages draw of a field of consciousness: bodies through an agent's projective chart.

The human page (the person's own agent) and the view (any chosen agent) draw the
same thing from these: the chart's bounds, the floor's distance lines mapped
through the chart, and each body seen as triangles in (right', up', z').
"""

from __future__ import annotations

import math

import numpy as np

from pcm_lib.geometry import body_vertices_world, projective_chart, world_to_local
from pcm_lib.params import ModelParams

FLOOR_LINES_M = (0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0)  # floor lines this far ahead of the eye


def chart_facts(p: ModelParams) -> dict:
    """The chart's bounds (right', up') of the field of view, and the floor's distance lines through it."""
    floor = []
    for d_m in FLOOR_LINES_M:
        half = d_m * math.tan(p.half_fov_h) * 1.5
        pts = np.array([[0.0, -half, d_m], [0.0, half, d_m]])  # (z, right, front) in metres, z = floor
        local = np.stack([pts[:, 0] - p.eye_height_m, pts[:, 1], pts[:, 2]], axis=-1) / p.unit_m
        ch = projective_chart(local, p.c)
        floor.append({"label": f"{d_m * 100:.0f} cm", "pts": np.round(ch[:, [1, 0]], 5).tolist()})
    return {"chart_extent": [math.tan(p.half_fov_h) / p.c, math.tan(p.half_fov_v) / p.c], "floor": floor}


def chart_triangles(scene, own_pose: np.ndarray, entries: list[tuple[str, int, np.ndarray]]) -> list[dict]:
    """Each seen body (label, entity index, world pose) as its faces through the chart of an agent at
    ``own_pose``: triangles of (right', up', z'), the faces behind the eye left out."""
    p = scene.params
    out = []
    for name, e, pose in entries:
        body = scene.bodies[e]
        local = world_to_local(body_vertices_world(body.vertices, np.asarray(pose, float)), own_pose, p)
        tris = local[body.faces]
        keep = (tris[..., 2] > 1e-3).all(axis=1)
        chart = projective_chart(tris[keep], p.c)
        out.append({"name": name, "entity": scene.names[e], "tris": np.round(chart[..., [1, 0, 2]], 5).tolist()})
    return out


__all__ = ["chart_facts", "chart_triangles", "FLOOR_LINES_M"]
