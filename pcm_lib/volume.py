"""The volume a body occupies in a viewer's chart, clipped to the represented field.

Appendix A and 'Perceived value': v_p is the volume of the body's image under
psi, restricted to the bounded field of view the subject represents (the half
space in front, a horizontal and vertical aperture, a far bound); v_tot is the
chart volume of that whole field.

Exactness without meshing.  For a closed, outward-wound mesh the indicator of
the body is the signed sum of the tetrahedra (eye, triangle) (winding number).
Intersected with the field K, a cone with its apex at the eye, each
tetrahedron becomes the cone from the eye over the triangle clipped to K's
four side planes, truncated at the far plane: the part of the clipped polygon
beyond the far plane is projected radially onto it.  phi maps rays from the eye
to rays and planes to planes, so the chart image of each piece is again a cone
over a planar polygon, whose volume is a fan of determinants.  No cap faces are
needed, and any closed mesh, convex or not, is exact.

The fast path classifies triangles first: wholly inside (one determinant),
wholly outside a side plane (zero), and clips only the rest, all vectorised.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .bodies import Body
from .geometry import body_vertices_world, projective_chart, world_to_local
from .params import ModelParams



def field_side_normals(params: ModelParams) -> np.ndarray:
    """Inward normals (up, right, front) of the four side planes of the field, (4, 3).

    Each plane passes through the eye, so the planes map onto themselves under
    phi (Appendix A: the chart keeps the eye's rays and planes).
    """
    return _side_normals(params.half_fov_h, params.half_fov_v)


@lru_cache(maxsize=64)
def _side_normals(half_h: float, half_v: float) -> np.ndarray:
    th, tv = np.tan(half_h), np.tan(half_v)
    normals = np.array(
        [
            [0.0, -1.0, th],  # right <= front tan(h)
            [0.0, 1.0, th],  # right >= -front tan(h)
            [-1.0, 0.0, tv],  # up <= front tan(v)
            [1.0, 0.0, tv],  # up >= -front tan(v)
        ]
    )
    normals.flags.writeable = False
    return normals


def field_volume(params: ModelParams) -> float:
    """v_tot: the chart volume of the bounded field (Appendix 'Perceived value').

    The field is the cone from the eye over the far rectangle at depth z_f; in
    the chart it is the cone over that rectangle scaled by 1/(c z_f + 1):
    v_tot = 4/3 tan(h) tan(v) z_f^3 / (c z_f + 1)^3.
    """
    zf, c = params.far_units, params.c
    return 4.0 / 3.0 * np.tan(params.half_fov_h) * np.tan(params.half_fov_v) * zf**3 / (c * zf + 1.0) ** 3


def _det3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """det[a, b, c] = a . (b x c), over the last axis."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    return a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)


def _clip_polygons(poly: np.ndarray, count: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One Sutherland-Hodgman pass over a batch of convex polygons.

    ``poly`` (M, K, 3) with ``count`` valid vertices each; ``dist`` (M, K) the
    signed distance of each vertex to the plane (kept where >= 0).  Only the
    polygons with a vertex outside are touched; the result has room for K + 1
    vertices, the most one convex cut can make.
    """
    m, k, _ = poly.shape
    idx = np.arange(k)
    valid = idx[None, :] < count[:, None]
    sub = np.flatnonzero(((dist < 0.0) & valid).any(axis=1))
    grown = np.concatenate([poly, np.zeros((m, 1, 3))], axis=1)
    if sub.size == 0:
        return grown, count
    p, c, d, v = poly[sub], count[sub], dist[sub], valid[sub]
    rows = np.arange(sub.size)[:, None]
    nxt = np.where(idx[None, :] + 1 < c[:, None], idx[None, :] + 1, 0)
    q, dq = p[rows, nxt], d[rows, nxt]
    in_p = d >= 0.0
    keep = v & in_p
    cross = v & (in_p != (dq >= 0.0))
    t = d / np.where(cross, d - dq, 1.0)
    inter = p + t[..., None] * (q - p)
    cand = np.stack([p, inter], axis=2).reshape(sub.size, 2 * k, 3)
    mask = np.stack([keep, cross], axis=2).reshape(sub.size, 2 * k)
    order = np.argsort(~mask, axis=1, kind="stable")[:, : k + 1]
    count = count.copy()
    grown[sub] = cand[rows, order]
    count[sub] = mask.sum(axis=1)
    return grown, count


def _fan_volume(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Signed volume of the cone from the origin over each planar polygon."""
    k = poly.shape[1]
    p0 = poly[:, :1, :]
    d = _det3(p0, poly[:, 1 : k - 1, :], poly[:, 2:k, :])  # (M, K-2)
    use = (np.arange(2, k)[None, :] < count[:, None])
    return np.where(use, d, 0.0).sum(axis=1) / 6.0


def _clipped_cone_volume(tris: np.ndarray, params: ModelParams) -> np.ndarray:
    """Chart volume of the eye-cones over triangles that straddle the field."""
    poly = tris
    count = np.full(tris.shape[0], 3)
    for n in field_side_normals(params):
        poly, count = _clip_polygons(poly, count, poly @ n)
    zf = params.far_units
    c = params.c
    near, n_near = _clip_polygons(poly, count, zf - poly[..., 2])
    beyond = np.flatnonzero(((poly[..., 2] > zf) & (np.arange(poly.shape[1])[None, :] < count[:, None])).any(axis=1))
    vol = _fan_volume(projective_chart(near, c), n_near)
    if beyond.size == 0:
        return vol
    far, n_far = _clip_polygons(poly[beyond], count[beyond], poly[beyond, :, 2] - zf)
    # beyond the far plane, the cone is cut at z_f: project radially onto it
    z = far[..., 2:3]
    far = np.where(z > 0.0, far * (zf / np.where(z > 0.0, z, 1.0)), far)
    vol[beyond] += _fan_volume(projective_chart(far, c), n_far)
    return vol


def triangle_cone_volumes(tris: np.ndarray, params: ModelParams) -> np.ndarray:
    """Signed chart volume of the eye-cone over each triangle, clipped to the field.

    ``tris`` (M, 3, 3) in viewer frames (units).  Summed over a closed mesh's
    triangles this is the chart volume of the mesh's part inside the field.
    """
    normals = field_side_normals(params)
    dist = tris @ normals.T  # (M, 3, 4)
    outside = (dist < 0.0).all(axis=1).any(axis=1)
    inside = (dist >= 0.0).all(axis=(1, 2)) & (tris[..., 2] <= params.far_units).all(axis=1)
    vol = np.zeros(tris.shape[0])
    if inside.any():
        mapped = projective_chart(tris[inside], params.c)
        vol[inside] = _det3(mapped[:, 0], mapped[:, 1], mapped[:, 2]) / 6.0
    rest = ~(inside | outside)
    if rest.any():
        vol[rest] = _clipped_cone_volume(tris[rest], params)
    return vol


def classify_placements(verts: np.ndarray, params: ModelParams) -> tuple[np.ndarray, np.ndarray]:
    """(inside, outside) masks for mesh placements (P, V, 3) in viewer frames.

    Inside: every vertex within the field, so v_p needs no clipping.  Outside:
    every vertex beyond one side plane, so v_p = 0.  The rest straddle.
    """
    ok = (verts @ field_side_normals(params).T) >= 0.0  # (P, V, 4)
    outside = (~ok).all(axis=1).any(axis=1)
    inside = ok.all(axis=(1, 2)) & (verts[..., 2] <= params.far_units).all(axis=1)
    return inside, outside


def inside_mesh_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """Chart volume of placements wholly inside the field: a sum of mapped tetrahedra."""
    t = projective_chart(verts, params.c)[:, faces]  # (P, F, 3, 3)
    return _det3(t[..., 0, :], t[..., 1, :], t[..., 2, :]).sum(axis=1) / 6.0


def mesh_chart_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of placements (P, V, 3) of one closed mesh, each in its viewer's frame (units)."""
    inside, outside = classify_placements(verts, params)
    vol = np.zeros(verts.shape[0])
    if inside.any():
        vol[inside] = inside_mesh_volumes(verts[inside], faces, params)
    rest = np.flatnonzero(~(inside | outside))
    if rest.size:
        vol[rest] = mesh_cone_volumes(verts[rest], faces, params)
    return vol


def mesh_cone_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of placements (P, V, 3) by clipping every triangle: exact in every case."""
    tris = verts[:, faces].reshape(-1, 3, 3)
    return triangle_cone_volumes(tris, params).reshape(verts.shape[0], len(faces)).sum(axis=1)


def apparent_volume(body: Body, body_poses: np.ndarray, viewer_poses: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of ``body`` placed at each of ``body_poses`` as seen from ``viewer_poses``.

    Poses are (..., 3) floor poses (metres, radians) broadcast together; the
    result has the broadcast leading shape.
    """
    body_poses, viewer_poses = np.broadcast_arrays(
        np.asarray(body_poses, dtype=float), np.asarray(viewer_poses, dtype=float)
    )
    shape = body_poses.shape[:-1]
    bp = body_poses.reshape(-1, 3)
    vp = viewer_poses.reshape(-1, 3)
    verts = world_to_local(body_vertices_world(body.vertices, bp), vp[:, None, :], params)  # (N, V, 3)
    return mesh_chart_volumes(verts, body.faces, params).reshape(shape)
