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

``triangle_cone_volumes`` classifies triangles first: wholly inside (one
determinant), wholly outside a side plane (zero), and clips only the rest, all
vectorised.  ``placement_volumes``, the planner's batched path, also does the
common straddling case, a triangle cut by a single side plane, in closed form
(the cut leaves a triangle or a quadrilateral), and lays its arrays out so that
numpy's inner loops run over placements and triangles.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .bodies import Body
from .geometry import body_vertices_world, projective_chart, world_to_local
from .params import ModelParams



def field_side_normals(params: ModelParams) -> np.ndarray:
    """Inward normals (up, right, front) of the four side planes of the field, (4, 3).

    Parameters
    ----------
    params : ModelParams
        Gives the apertures ``fov_h_deg`` and ``fov_v_deg``.

    Returns
    -------
    ndarray, shape (4, 3), read-only
        The normals n of the planes n . p = 0 bounding right, left, up and down;
        a point p of a viewer's frame is on the field's side where n . p >= 0.

    Notes
    -----
    Each plane passes through the eye, so the planes map onto themselves under
    phi (Appendix A.2: the chart keeps the eye's rays and planes).  The field's
    angles are an open choice (docs/model.md, row 'field of view').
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

    Parameters
    ----------
    params : ModelParams
        Gives the apertures, the far bound z_f (``far_units``) and c.

    Returns
    -------
    float
        v_tot in chart units^3.

    Notes
    -----
    Section 4.3 and Appendix B.5.1 'Perceived value': 'the total volume of the
    bounded field of view of the subject in its projective chart'.  The field
    is the cone from the eye over the far rectangle at depth z_f; in the chart
    it is the cone over that rectangle scaled by 1/(c z_f + 1):

        v_tot = 4/3 tan(h) tan(v) z_f^3 / (c z_f + 1)^3,

    h and v the half apertures (docs/model.md, rows 'field of view' and 'far
    bound').
    """
    zf, c = params.far_units, params.c
    return 4.0 / 3.0 * np.tan(params.half_fov_h) * np.tan(params.half_fov_v) * zf**3 / (c * zf + 1.0) ** 3


def reference_volume(params: ModelParams) -> float:
    """v_tot of mu: ``reference_volume_units3`` when set, else ``field_volume``.

    Parameters
    ----------
    params : ModelParams
        Gives ``reference_volume_units3`` and, when it is None, the field.

    Returns
    -------
    float
        v_tot in chart units^3.

    Notes
    -----
    Appendix B.5.1 'Perceived value': 'a reference volume, e.g. the total volume
    encompassed by the FoC' (docs/model.md, row 'reference volume v_tot').
    """
    if params.reference_volume_units3 is not None:
        return float(params.reference_volume_units3)
    return float(field_volume(params))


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
    grown = np.concatenate([poly, np.zeros((m, 1, 3))], axis=1)
    if not (dist < 0.0).any():  # no vertex beyond the plane, used or not: nothing to cut
        return grown, count
    idx = np.arange(k)
    valid = idx[None, :] < count[:, None]
    sub = np.flatnonzero(((dist < 0.0) & valid).any(axis=1))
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

    Parameters
    ----------
    tris : ndarray, shape (M, 3, 3)
        M triangles (corner, up/right/front) in a viewer's frame, in model units,
        wound outward on a closed mesh.
    params : ModelParams
        Gives the field (apertures, far bound) and c.

    Returns
    -------
    ndarray, shape (M,)
        Signed volumes in chart units^3.  Summed over a closed mesh's triangles
        this is the chart volume of the mesh's part inside the field.

    Notes
    -----
    The v_p of Section 4.3 'Perceived value and basic cost function', exact
    clipping to the field being an open choice (docs/model.md, row 'clipping of
    a body partly out of the field').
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

    Parameters
    ----------
    verts : ndarray, shape (P, V, 3)
        P placements of a mesh's V vertices, each in its viewer's frame (up,
        right, front), in model units.
    params : ModelParams
        Gives the field (apertures, far bound).

    Returns
    -------
    inside : ndarray of bool, shape (P,)
        Every vertex within the field, so v_p needs no clipping.
    outside : ndarray of bool, shape (P,)
        Every vertex beyond one side plane, or every vertex beyond the far
        plane, so v_p = 0.

    Notes
    -----
    The rest straddle.  (A body wholly beyond the far plane must not be
    clipped: its cones projected onto the far plane cancel only up to rounding,
    and the quartic root of perceived value, Section 4.3, turns a 1e-16 residue
    into 1e-4.)  The field is that of docs/model.md, row 'field of view'.
    """
    ok = (verts @ field_side_normals(params).T) >= 0.0  # (P, V, 4)
    outside = (~ok).all(axis=1).any(axis=1) | (verts[..., 2] > params.far_units).all(axis=1)
    inside = ok.all(axis=(1, 2)) & (verts[..., 2] <= params.far_units).all(axis=1)
    return inside, outside


def inside_mesh_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """Chart volume of placements wholly inside the field: a sum of mapped tetrahedra.

    Parameters
    ----------
    verts : ndarray, shape (P, V, 3)
        P placements of a closed mesh, each in its viewer's frame, in model units,
        every vertex inside the field (``classify_placements``).
    faces : ndarray of int, shape (F, 3)
        The mesh's outward-wound triangles.
    params : ModelParams
        Gives c.

    Returns
    -------
    ndarray, shape (P,)
        v_p in chart units^3: the sum over faces of det(phi(a), phi(b), phi(c)) / 6.

    Notes
    -----
    The v_p of Section 4.3 'Perceived value and basic cost function' under the
    chart phi of Appendix A.2.
    """
    return inside_face_determinants(verts, faces, params).sum(axis=1) / 6.0


def inside_face_determinants(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """det(phi(a), phi(b), phi(c)) of every face of placements wholly inside the field, (P, F).

    Parameters
    ----------
    verts : ndarray, shape (P, V, 3)
        The placed vertices, as ``inside_mesh_volumes`` takes them.
    faces : ndarray of int, shape (F, 3)
        The triangles (vertex indices), wound outward.
    params : ModelParams
        The chart's c.

    Returns
    -------
    ndarray, shape (P, F)
        Six times the signed chart volume of each face's cone.  Laid out face
        major (the gather's order), so that a sum over faces of several
        placements runs face after face; a lone placement's row is contiguous
        and numpy sums it pairwise (``face_sums`` gives both).

    Notes
    -----
    The v_p of Section 4.3 under the chart phi of Appendix A.2, before the sum.
    """
    t = projective_chart(verts, params.c)[:, faces]  # (P, F, 3, 3)
    return _det3(t[..., 0, :], t[..., 1, :], t[..., 2, :])


def face_sums(dets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's sum of ``dets`` (P, F) / 6, as ``inside_mesh_volumes`` gives it among others and alone, (P,) each.

    Parameters
    ----------
    dets : ndarray, shape (P, F)
        Face determinants (``inside_face_determinants``).

    Returns
    -------
    among : ndarray, shape (P,)
        The sums of a call of two or more placements: face after face.
    alone : ndarray, shape (P,)
        The sums of a call of one placement: numpy's pairwise sum of a contiguous row.

    Notes
    -----
    v_p of Section 4.3.  The two differ in the last bits; a field computed
    with others in one batch has the first, a batch with one inside placement
    of a body the second.
    """
    rows = np.ascontiguousarray(dets)
    among = np.add.reduce(np.ascontiguousarray(np.concatenate([rows, rows[:1]]).T), axis=0)[:-1]
    return among / 6.0, rows.sum(axis=1) / 6.0


def mesh_chart_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of placements (P, V, 3) of one closed mesh, each in its viewer's frame (units).

    Parameters
    ----------
    verts : ndarray, shape (P, V, 3)
        P placements of the mesh's V vertices, each in its viewer's frame (up,
        right, front), in model units.
    faces : ndarray of int, shape (F, 3) or (P, F, 3)
        The mesh's outward-wound triangles, shared or per placement.
    params : ModelParams
        Gives the field and c.

    Returns
    -------
    ndarray, shape (P,)
        v_p in chart units^3, clipped to the field.

    Notes
    -----
    Section 4.3 'Perceived value and basic cost function' and Appendix B.5.1:
    v_p, the volume of the entity in the subject's chart (``placement_volumes``
    in the layout it wants).
    """
    return placement_volumes(np.ascontiguousarray(np.transpose(verts, (2, 1, 0))), faces, params)


def placement_volumes(verts: np.ndarray, faces: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of mesh placements given as coordinate planes, (xyz, V, P) in viewer frames (units), (P,).

    Parameters
    ----------
    verts : ndarray, shape (3, V, P)
        The mesh's V vertices for P placements, coordinate-major (up, right,
        front), each in its viewer's frame, in model units.
    faces : ndarray of int, shape (F, 3) or (P, F, 3)
        The mesh's outward-wound triangles, shared or per placement.
    params : ModelParams
        Gives the field and c.

    Returns
    -------
    ndarray, shape (P,)
        v_p in chart units^3, clipped to the field.

    Notes
    -----
    The v_p of Section 4.3 and Appendix B.5.1 'Perceived value', clipped as in
    docs/model.md, row 'clipping of a body partly out of the field'.  A
    placement beyond a side plane, or wholly beyond the far plane, is exactly 0
    (as in ``classify_placements``); the triangles of the others go through
    ``_corner_volumes``.

    Layout is what makes this fast: numpy loops over the innermost axis, so the
    long axis (placements, triangles) is kept innermost and coordinates, corners
    and planes outermost (structure of arrays).  Each vertex carries its side
    plane distances and its code, so that one gather makes the triangles.
    """
    v, n = verts.shape[1:]
    pts = np.empty((8, v, n))  # per vertex: xyz, its distances to the four side planes, its code
    pts[:3] = verts
    d = pts[3:7]
    np.matmul(field_side_normals(params), verts.reshape(3, -1), out=d.reshape(4, -1))
    seen = ((np.minimum.reduce(np.maximum.reduce(d, axis=1), axis=0) >= 0.0)
            & (np.minimum.reduce(verts[2], axis=0) <= params.far_units)).nonzero()[0]
    vol = np.zeros(n)
    if seen.size == 0:
        return vol
    _codes(d, verts[2], params.far_units, out=pts[7])
    corners = _placement_triangles(pts, faces, seen)  # (8, corner, F * S), face-major
    vol[seen] = np.add.reduce(_corner_volumes(corners, params).reshape(faces.shape[-2], -1), axis=0)
    return vol


def _codes(d: np.ndarray, z: np.ndarray, far: float, out: np.ndarray | None = None) -> np.ndarray:
    """Each point's code (as a float): bit j if beyond side plane j (distances d (4, ...)), bit 4 beyond the far plane."""
    beyond = np.empty((5,) + z.shape, dtype=bool)
    np.less(d, 0.0, out=beyond[:4])
    np.greater(z, far, out=beyond[4])
    if out is None:
        out = np.empty(z.shape)
    np.matmul(_CODE_BITS, beyond.reshape(5, -1), out=out.reshape(-1))
    return out


def _placement_triangles(points: np.ndarray, faces: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Per-corner values (C, corner, F * W) of the faces of placements ``which``, from (C, V, P).

    take, not fancy indexing: indexing behind a slice takes a slow path.
    """
    sel = points.take(which, axis=2)  # (C, V, W)
    if faces.ndim == 2:
        out = sel.take(faces.T, axis=1)  # (C, corner, F, W)
    else:
        flat = faces[which].transpose(2, 1, 0) * which.size + np.arange(which.size)  # (corner, F, W) into (V, W)
        out = sel.reshape(len(sel), -1).take(flat, axis=1)
    return out.reshape(len(sel), 3, -1)


def _cone_dets(t: np.ndarray, c: float) -> np.ndarray:
    """det of the chart images of triangles t (xyz, corner, M), / 6: the signed cone volume of each."""
    (a0, b0, c0), (a1, b1, c1), (a2, b2, c2) = t / (c * t[2] + 1.0)  # phi, then coordinate by corner
    return (a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)) / 6.0


def _plane_distances(points: np.ndarray, params: ModelParams) -> np.ndarray:
    """Signed distances (4, ...) of points (xyz, ...) to the field's side planes, as one 2-D product."""
    return (field_side_normals(params) @ points.reshape(3, -1)).reshape(4, *points.shape[1:])


def cut_cone_volumes(tris: np.ndarray, params: ModelParams) -> np.ndarray:
    """``triangle_cone_volumes`` (M, 3, 3) -> (M,), the common straddling case in closed form.

    Parameters
    ----------
    tris : ndarray, shape (M, 3, 3)
        M triangles (corner, up/right/front) in a viewer's frame, in model units.
    params : ModelParams
        Gives the field and c.

    Returns
    -------
    ndarray, shape (M,)
        Signed volumes in chart units^3, equal to ``triangle_cone_volumes``.

    Notes
    -----
    The v_p of Section 4.3, clipped as in docs/model.md, row 'clipping of a
    body partly out of the field'.
    """
    t = np.ascontiguousarray(np.transpose(tris, (2, 1, 0)))  # (xyz, corner, M)
    d = _plane_distances(t, params)  # (4, corner, M)
    return _corner_volumes(np.concatenate([t, d, _codes(d, t[2], params.far_units)[None]]), params)


def _triangle_cases() -> np.ndarray:
    """How a triangle meets the field, by its corners' codes c0 + 32 c1 + 1024 c2 (see ``_codes``).

    0: beyond a side plane (all three corners beyond it); 1: wholly inside; 2:
    clipped polygon by polygon (beyond the far plane, or cut by several side
    planes); 4 + 8 plane + 2 lone + kept: cut by one side plane only, ``lone``
    the corner alone on its side, ``kept`` whether that corner is inside.
    """
    c = np.arange(1 << 15)[None] >> np.array([[0], [5], [10]]) & 31  # (corner, code)
    side = (c[0] | c[1] | c[2]) & 15
    outside = (c[0] & c[1] & c[2] & 15) != 0
    near = ((c[0] | c[1] | c[2]) & 16) == 0
    plane = np.select([side == 1, side == 2, side == 4, side == 8], [0, 1, 2, 3], -1)
    out = (c & side) != 0  # (corner, code) beyond the cutting plane
    lone = np.where(out.sum(axis=0) == 1, out.argmax(axis=0), (~out).argmax(axis=0))
    cases = np.where(outside, 0, np.where(near & (side == 0), 1, 2))
    one = near & (plane >= 0) & ~outside
    cases[one] = (4 + 8 * plane + 2 * lone + (out.sum(axis=0) == 2))[one]
    cases = cases.astype(np.int32)
    cases.flags.writeable = False
    return cases


_CODE_BITS = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
_CORNER_WEIGHTS = np.array([1.0, 32.0, 1024.0])
_TRIANGLE_CASES = _triangle_cases()
_ROLL = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])  # [i, lone]: the corner i places after the lone one


def _corner_volumes(corners: np.ndarray, params: ModelParams) -> np.ndarray:
    """Signed chart volume of the eye-cone over each triangle, clipped to the field, (M,).

    ``corners`` (8, corner, M): each corner's xyz, distances to the four side
    planes and code.  Wholly inside: the cone's determinant; beyond a side plane:
    0.  Cut by one side plane only, before the far plane: the cut leaves the tip
    (a, p, q), a the corner alone on its side, or the rest (p, b, c, q), whose
    cone is the whole triangle's minus the tip's (phi keeps planes, so the split
    of the triangle is a split of its chart image); p on a->b and q on c->a are
    placed as in ``_clip_polygons``.  Every determinant in one pass; the rest
    (``_triangle_cases``) are clipped polygon by polygon.
    """
    t = corners[:3]
    m = t.shape[2]
    case = _TRIANGLE_CASES.take((_CORNER_WEIGHTS @ corners[7]).astype(np.intp))
    one = (case >= 4).nonzero()[0]
    u = case.take(one) - 4
    at = _ROLL.take(u >> 1 & 3, axis=1) * m + one  # (corner, K): a, b, c of each cut triangle
    a, b, cc = t.reshape(3, -1).take(at, axis=1).transpose(1, 0, 2)
    da, db, dc = corners[3:7].reshape(-1).take((u >> 3) * (3 * m) + at)  # their distances to the cutting plane
    tips = np.stack([a, a + (da / (da - db)) * (b - a), cc + (dc / (dc - da)) * (a - cc)], axis=1)
    det = _cone_dets(np.concatenate([t, tips], axis=2), params.c)
    vol = np.where(case == 1, det[:m], 0.0)
    tip = det[m:]
    vol[one] = np.where(u & 1, tip, det.take(one) - tip)
    rest = (case == 2).nonzero()[0]
    if rest.size:
        vol[rest] = _clipped_cone_volume(np.ascontiguousarray(np.transpose(t[:, :, rest], (2, 1, 0))), params)
    return vol


def apparent_volume(body: Body, body_poses: np.ndarray, viewer_poses: np.ndarray, params: ModelParams) -> np.ndarray:
    """v_p of ``body`` placed at each of ``body_poses`` as seen from ``viewer_poses``.

    Parameters
    ----------
    body : Body
        The body's closed mesh, in metres in its own frame.
    body_poses : ndarray, shape (..., 3)
        Floor poses (x, y, theta) of the body, in metres and radians.
    viewer_poses : ndarray, shape (..., 3), broadcastable with ``body_poses``
        Floor poses of the viewers.
    params : ModelParams
        Gives the unit, the eye height, the field and c.

    Returns
    -------
    ndarray, the broadcast leading shape
        v_p in chart units^3, clipped to the viewer's field.

    Notes
    -----
    Section 4.3 'Perceived value and basic cost function' and Appendix B.5.1
    'Perceived value': v_p is the volume of the body's image under psi_a
    (Appendix A.2), restricted to the bounded field of view; by Stevens' law
    (Appendix A.2, Theorem) v_p / v ~ 1 / (c z)^4 far in front.
    """
    body_poses, viewer_poses = np.broadcast_arrays(
        np.asarray(body_poses, dtype=float), np.asarray(viewer_poses, dtype=float)
    )
    shape = body_poses.shape[:-1]
    bp = body_poses.reshape(-1, 3)
    vp = viewer_poses.reshape(-1, 3)
    verts = world_to_local(body_vertices_world(body.vertices, bp), vp[:, None, :], params)  # (N, V, 3)
    return mesh_chart_volumes(verts, body.faces, params).reshape(shape)
