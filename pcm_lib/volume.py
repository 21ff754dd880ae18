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


def _triangles(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(P, F, 3, 3) triangles of placements (P, V, 3); ``faces`` (F, 3), or (P, F, 3) per placement."""
    if faces.ndim == 2:
        return verts[:, faces]
    return verts[np.arange(len(verts))[:, None, None], faces]


def inside_mesh_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """Chart volume of placements wholly inside the field: a sum of mapped tetrahedra."""
    t = _triangles(projective_chart(verts, params.c), faces)  # (P, F, 3, 3)
    return _det3(t[..., 0, :], t[..., 1, :], t[..., 2, :]).sum(axis=1) / 6.0


def mesh_chart_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of placements (P, V, 3) of one closed mesh, each in its viewer's frame (units)."""
    return placement_volumes(np.swapaxes(verts, 0, 1), faces, params)


def placement_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of mesh placements given vertex-major, (V, P, 3) in viewer frames (units), (P,).

    ``faces`` (F, 3), or (P, F, 3) per placement.  Placements wholly beyond a side
    plane are 0; the triangles of the others go through ``cut_cone_volumes``.

    Layout is what makes this fast: numpy loops over the innermost axis, so the
    long axis (placements, triangles) is kept innermost and coordinates, corners
    and planes outermost (structure of arrays).  The AoS functions (``projective_chart``,
    ``_det3``) are handed ``moveaxis`` views of that memory.
    """
    d = _plane_distances(verts, params)  # (V, P, 4)
    top = d.max(axis=0)  # (P, 4) each plane's largest vertex distance
    seen = np.flatnonzero(np.minimum(np.minimum(top[:, 0], top[:, 1]), np.minimum(top[:, 2], top[:, 3])) >= 0.0)
    vol = np.zeros(verts.shape[1])
    if seen.size == 0:
        return vol
    # np.take, not fancy indexing: indexing behind a slice takes a slow path
    pts = np.take(verts, seen, axis=1).transpose(2, 0, 1)  # (3, V, S)
    dist = np.take(d, seen, axis=1).transpose(2, 0, 1)  # (4, V, S)
    if faces.ndim == 2:
        tris, tri_d = np.take(pts, faces.T, axis=1), np.take(dist, faces.T, axis=1)  # (3, 3, F, S), (4, 3, F, S)
    else:
        flat = faces[seen].transpose(2, 1, 0) * seen.size + np.arange(seen.size)  # (corner, F, S) into (V, S)
        tris = np.take(pts.reshape(3, -1), flat, axis=1)
        tri_d = np.take(dist.reshape(4, -1), flat, axis=1)
    n_faces = tris.shape[2]
    cones = _cut_cone_volumes(tris.reshape(3, 3, -1), tri_d.reshape(4, 3, -1), params)
    vol[seen] = cones.reshape(n_faces, seen.size).sum(axis=0)
    return vol


def sphere_outside(centres: np.ndarray, radii: np.ndarray, params: ModelParams) -> np.ndarray:
    """Whether each ball (centres (Q, 3) in viewer frames, radii (Q,), units) is wholly beyond a side plane.

    Conservative by a relative 1e-9: a body inside such a ball has every vertex
    beyond that plane, so its v_p is 0 (``classify_placements``'s 'outside').
    """
    normals = field_side_normals(params)
    reach = radii * (1.0 + 1e-9) + 1e-12
    d = centres @ normals.T + reach[:, None] * np.linalg.norm(normals, axis=1)  # (Q, 4)
    return np.minimum(np.minimum(d[:, 0], d[:, 1]), np.minimum(d[:, 2], d[:, 3])) < 0.0


def _plane_distances(points: np.ndarray, params: ModelParams) -> np.ndarray:
    """Signed distances (..., 4) of points (..., 3) to the field's side planes, as one 2-D product."""
    return (points.reshape(-1, 3) @ field_side_normals(params).T).reshape(*points.shape[:-1], 4)


def cut_cone_volumes(tris: np.ndarray, params: ModelParams) -> np.ndarray:
    """``triangle_cone_volumes`` (M, 3, 3) -> (M,), the common straddling case in closed form."""
    soa = np.ascontiguousarray(np.transpose(tris, (2, 1, 0)))  # (xyz, corner, M)
    return _cut_cone_volumes(soa, (field_side_normals(params) @ soa.reshape(3, -1)).reshape(4, 3, -1), params)


_PLANE_BITS = np.array([1.0, 2.0, 4.0, 8.0])
_SINGLE_PLANE = np.full(16, -1)  # the plane of a one-bit code, -1 otherwise
_SINGLE_PLANE[[1, 2, 4, 8]] = [0, 1, 2, 3]


def _cut_cone_volumes(t: np.ndarray, d: np.ndarray, params: ModelParams) -> np.ndarray:
    """Cone volumes of triangles t (xyz, corner, M) with side-plane distances d (plane, corner, M).

    Wholly inside: one determinant; beyond a side plane: 0.  Cut by one side
    plane only, before the far plane: ``_one_cut_cone_volumes``.  Only the rest
    are clipped polygon by polygon (``_clipped_cone_volume``).
    """
    neg = d < 0.0
    cut = _PLANE_BITS @ (neg[:, 0] | neg[:, 1] | neg[:, 2])  # which planes have a vertex beyond them
    outside = _PLANE_BITS @ (neg[:, 0] & neg[:, 1] & neg[:, 2]) > 0.0  # some plane has all three
    z = t[2]
    near = np.maximum(np.maximum(z[0], z[1]), z[2]) <= params.far_units
    mapped = projective_chart(t.transpose(1, 2, 0), params.c)  # (corner, M, xyz) view
    whole = _det3(mapped[0], mapped[1], mapped[2]) / 6.0
    vol = np.where(near & (cut == 0.0), whole, 0.0)
    plane = _SINGLE_PLANE[cut.astype(np.int64)]
    one = np.flatnonzero(near & (plane >= 0) & ~outside)
    if one.size:
        m = t.shape[2]
        d_one = np.take(d, (plane[one] * 3 * m + one) + m * np.arange(3)[:, None])  # (corner, K): its plane's
        vol[one] = _one_cut_cone_volumes(np.take(t, one, axis=2), d_one, whole[one], params.c)
    rest = np.flatnonzero(~outside & (~near | (plane < 0) & (cut > 0.0)))
    if rest.size:
        vol[rest] = _clipped_cone_volume(np.ascontiguousarray(np.transpose(t[:, :, rest], (2, 1, 0))), params)
    return vol


_KEPT_BITS = np.array([1.0, 2.0, 4.0])
_LONE = np.array([0, 0, 1, 2, 2, 1, 0, 0])  # by kept code: the corner alone on its side


def _one_cut_cone_volumes(t: np.ndarray, d: np.ndarray, whole: np.ndarray, c: float) -> np.ndarray:
    """Chart volume of eye-cones over triangles t (xyz, corner, K) cut by one plane; d (corner, K).

    Rolled so that the corner alone on its side comes first, (a, b, c) keeps
    the tip (a, p, q) if a is kept, else the rest (p, b, c, q), whose cone is
    the ``whole`` triangle's minus the tip's (phi keeps planes, so the split of
    the triangle is a split of its chart image).  p on a->b and q on c->a are
    placed as in ``_clip_polygons``.
    """
    k = t.shape[2]
    order = (_LONE[(_KEPT_BITS @ (d >= 0.0)).astype(np.int64)] + np.arange(3)[:, None]) % 3
    at = order * k + np.arange(k)  # (corner, K) into (corner, K) flattened
    v, (da, db, dc) = np.take(t.reshape(3, -1), at, axis=1), np.take(d, at)
    a, b, cc = v[:, 0], v[:, 1], v[:, 2]
    p = a + (da / (da - db)) * (b - a)
    q = cc + (dc / (dc - da)) * (a - cc)
    ma, mp, mq = projective_chart(np.stack([a, p, q], axis=1).transpose(1, 2, 0), c)  # (K, xyz) views
    tip = _det3(ma, mp, mq) / 6.0
    return np.where(da >= 0.0, tip, whole - tip)


def mesh_cone_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of placements (P, V, 3) by clipping every triangle: exact in every case."""
    tris = _triangles(verts, faces)
    return triangle_cone_volumes(tris.reshape(-1, 3, 3), params).reshape(tris.shape[:2]).sum(axis=1)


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
