"""Chart volumes v_p and v_tot (Appendix A; 'Perceived value'), against independent oracles.

Three oracles, none of which shares code with pcm_lib's clipping:

* a midpoint-rule integral of det(d phi) = 1/(c z + 1)^4 over body ∩ field on a
  regular grid, with membership in the field tested analytically and membership
  in the body by a generalised winding number (van Oosterom-Strackee solid
  angles) computed here from the mesh triangles;
* trimesh: the body mesh sliced and capped by the field's five planes, mapped
  vertex-wise through phi (phi keeps planes, so the image of a polyhedron is the
  polyhedron of the mapped vertices), then ``.volume``;
* closed forms (v_tot, an axis-aligned box on the line of sight, segments).

The viewer frame (up, right, front) in units is re-implemented here
(``to_viewer_frame``) so that ``apparent_volume`` is checked end to end.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate
from shapely.geometry import Polygon
from trimesh.intersections import slice_mesh_plane

from pcm_lib.bodies import Body, CUBE_EDGE_M, box_body, cube_body
from pcm_lib.geometry import chart_matrix, projective_chart
from pcm_lib.params import ModelParams
from pcm_lib.volume import (
    _clipped_cone_volume,
    apparent_volume,
    classify_placements,
    cut_cone_volumes,
    field_volume,
    mesh_chart_volumes,
    triangle_cone_volumes,
)

# a field reaching 4.4 m, beyond every distance these geometric checks place a body at (the
# default far bound is the arena's, 1 m: docs/model.md)
P = ModelParams(far_units=100.0)
CUBE = cube_body()


# --------------------------------------------------------------------------------------
# independent helpers
# --------------------------------------------------------------------------------------


def place_body(vertices_m: np.ndarray, pose) -> np.ndarray:
    """Body-frame vertices (V, 3) placed at a floor pose (x, y, theta): rotation about Z."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    v = np.asarray(vertices_m, dtype=float)
    return np.stack([x + c * v[:, 0] - s * v[:, 1], y + s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=-1)


def to_viewer_frame(points_m: np.ndarray, viewer_pose, params: ModelParams) -> np.ndarray:
    """World points (metres) -> (up, right, front) in units, eye at the origin.

    forward = (cos theta, sin theta); right = forward turned by -90 degrees = (sin, -cos).
    """
    x, y, th = viewer_pose
    p = np.asarray(points_m, dtype=float)
    dx, dy = p[:, 0] - x, p[:, 1] - y
    c, s = math.cos(th), math.sin(th)
    up = p[:, 2] - params.eye_height_m
    right = s * dx - c * dy
    front = c * dx + s * dy
    return np.stack([up, right, front], axis=-1) / params.unit_m


def relative_pose(viewer_pose, forward_m: float, left_m: float, heading: float) -> np.ndarray:
    """A body pose given in the viewer's floor frame (forward, left, heading relative to viewer's)."""
    x, y, th = viewer_pose
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * forward_m - s * left_m, y + s * forward_m + c * left_m, th + heading])


def winding_number(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Generalised winding number of a closed outward mesh at points (N, 3).

    Sum over triangles of the signed solid angle (van Oosterom & Strackee 1983):
    tan(Omega/2) = a.(b x c) / (|a||b||c| + (a.b)|c| + (a.c)|b| + (b.c)|a|), then / 4 pi.
    """
    w = np.zeros(len(points))
    for a0, b0, c0 in tris:
        a, b, c = a0 - points, b0 - points, c0 - points
        la = np.sqrt(np.einsum("ij,ij->i", a, a))
        lb = np.sqrt(np.einsum("ij,ij->i", b, b))
        lc = np.sqrt(np.einsum("ij,ij->i", c, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("ij,ij->i", a, b) * lc
            + np.einsum("ij,ij->i", a, c) * lb
            + np.einsum("ij,ij->i", b, c) * la
        )
        w += 2.0 * np.arctan2(num, den)
    return w / (4.0 * np.pi)


def in_field(pts: np.ndarray, params: ModelParams) -> np.ndarray:
    """Analytic membership in the bounded field of view (points in (up, right, front) units)."""
    th, tv = math.tan(params.half_fov_h), math.tan(params.half_fov_v)
    up, right, front = pts[:, 0], pts[:, 1], pts[:, 2]
    return (np.abs(right) <= front * th) & (np.abs(up) <= front * tv) & (front <= params.far_units)


def grid_chart_volume(tris: np.ndarray, params: ModelParams, n_points: int = 200_000) -> float:
    """Midpoint rule for the integral of 1/(c z + 1)^4 over (body ∩ field), tris in units.

    A regular grid over the body's bounding box, cut to 0 <= front <= far, with
    two precautions against the rule's O(h) bias on faces aligned with the grid:
    the up and front ranges are tight (the floor, the body's top and the far
    plane are then tiled exactly by the cells) and the cell aspect ratios are
    irrational-ish (so that no row of samples lies along a side plane), the
    right range being padded asymmetrically for the same reason.
    """
    flat = tris.reshape(-1, 3)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    lo[2] = max(lo[2], 0.0)
    hi[2] = min(hi[2], params.far_units)
    ext = hi - lo
    lo[1] -= 0.0137 * ext[1]
    hi[1] += 0.0291 * ext[1]
    ext = hi - lo
    aspect = np.array([1.0, 0.85, 0.85 * 1.6180339887])  # up : right : front cell sizes
    h0 = (np.prod(ext / aspect) / n_points) ** (1.0 / 3.0)
    n = np.maximum(np.ceil(ext / (h0 * aspect)).astype(int), 4)
    h = ext / n
    axes = [lo[i] + h[i] * (np.arange(n[i]) + 0.5) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    q = grid[in_field(grid, params)]
    inside = winding_number(q, tris) > 0.5
    z = q[inside, 2]
    return float(np.sum((params.c * z + 1.0) ** -4) * np.prod(h))


def field_planes(params: ModelParams):
    """(inward normal, point) of the field's five planes, in (up, right, front) units."""
    th, tv = math.tan(params.half_fov_h), math.tan(params.half_fov_v)
    o = np.zeros(3)
    return [
        (np.array([0.0, -1.0, th]), o),  # right <= front tan h
        (np.array([0.0, 1.0, th]), o),  # -right <= front tan h
        (np.array([-1.0, 0.0, tv]), o),  # up <= front tan v
        (np.array([1.0, 0.0, tv]), o),  # -up <= front tan v
        (np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, params.far_units])),  # front <= far
    ]


class OracleOpen(AssertionError):
    """The oracle could not close the clipped mesh."""


def sliced_oracle(verts_units: np.ndarray, faces: np.ndarray, params: ModelParams) -> float:
    """Exact v_p by trimesh: slice+cap by the five planes, map the vertices by phi, take .volume.

    A plane that does not cut the mesh is handled here (kept whole / empty),
    because trimesh's cap step needs networkx (not installed) whenever the cut
    is not exactly one polygon: an empty cut, or a non-convex body cut in two.
    Convex bodies never hit that; for the L prism, such cuts raise
    ModuleNotFoundError and the caller skips the placement.  Capping a cut of an
    already capped mesh can leave it open, depending on the last bits of the
    vertices (so on the CPU's floating point kernels); the field is the same
    intersection in any order of its planes, so the next order is tried until
    trimesh closes the mesh (none: ``OracleOpen``).
    """
    planes = field_planes(params)
    for order in itertools.permutations(range(len(planes))):
        mesh = trimesh.Trimesh(verts_units, faces, process=False)
        for normal, origin in (planes[k] for k in order):
            d = (mesh.vertices - origin) @ normal
            if (d <= 0.0).all():
                return 0.0
            if (d >= 0.0).all():
                continue
            mesh = slice_mesh_plane(mesh, normal, origin, cap=True)
            if mesh is None or len(mesh.faces) == 0:
                return 0.0
        if mesh.is_watertight:
            break
    else:
        raise OracleOpen("trimesh left every order's cut open")
    return float(trimesh.Trimesh(projective_chart(mesh.vertices, params.c), mesh.faces, process=False).volume)


def straddles(verts_units: np.ndarray, params: ModelParams) -> list[bool]:
    """For each of the five planes: does the point set have vertices strictly on both sides?"""
    out = []
    for normal, origin in field_planes(params):
        d = (verts_units - origin) @ normal
        out.append(bool((d > 0).any() and (d < 0).any()))
    return out


def l_prism_body() -> Body:
    """A non-convex closed mesh: an L-shaped polygon extruded upward (metres)."""
    poly = Polygon([(0, 0), (0.09, 0), (0.09, 0.03), (0.03, 0.03), (0.03, 0.08), (0, 0.08)])
    return Body.from_trimesh("L", trimesh.creation.extrude_polygon(poly, 0.05))


L_BODY = l_prism_body()


def axis_box_in_view(center_units, edges_units) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box in the viewer frame (units): (vertices, outward faces)."""
    b = trimesh.creation.box(extents=edges_units)
    return np.asarray(b.vertices) + np.asarray(center_units, dtype=float), np.asarray(b.faces)


# --------------------------------------------------------------------------------------
# 1. exactness against a fine numerical integration of det(d phi) over body ∩ field
# --------------------------------------------------------------------------------------

VIEWER = np.array([0.37, -0.21, 2.1])  # an arbitrary world pose: the result must not depend on it

# name: (body, params, body pose relative to the viewer (forward, left, heading), planes it must straddle)
# planes: 0 right edge, 1 left edge, 2 top, 3 bottom, 4 far
GRID_CASES = {
    "cube_inside": (CUBE, P, (0.30, 0.02, 0.4), []),
    "cube_side_plane": (CUBE, P, (0.25, 0.235, 0.3), [1]),
    "cube_bottom_plane": (CUBE, P, (0.06, 0.005, 0.2), [3]),
    "cube_top_plane": (CUBE, ModelParams(eye_height_m=0.004), (0.055, -0.004, -0.25), [2]),
    "cube_far_plane": (CUBE, ModelParams(far_units=8), (0.35, 0.01, 0.5), [4]),
    "cube_partly_behind": (CUBE, P, (0.012, 0.003, 0.7), [0, 1, 2, 3]),
    "L_prism_inside": (L_BODY, P, (0.25, 0.03, 0.3), []),
    "L_prism_straddling": (L_BODY, P, (0.09, -0.06, -0.9), [0, 3]),
}


def whole_body_chart_volume(verts_units: np.ndarray, faces: np.ndarray, c: float) -> float:
    """Chart volume of the whole body, unclipped: the mapped mesh's signed tetrahedra from 0."""
    t = projective_chart(verts_units, c)[faces]
    return float(np.linalg.det(t).sum() / 6.0)


GRID_POINTS = 400_000
GRID_REL_TOL = 1e-2  # measured |v_p / grid - 1| <= 2.7e-3 over these cases at 4e5 samples


@pytest.mark.parametrize("name", list(GRID_CASES))
def test_apparent_volume_matches_grid_integral_of_jacobian(name):
    body, params, rel, must_straddle = GRID_CASES[name]
    body_pose = relative_pose(VIEWER, *rel)
    verts = to_viewer_frame(place_body(body.vertices, body_pose), VIEWER, params)
    flags = straddles(verts, params)
    assert [i for i, f in enumerate(flags) if f] == must_straddle, flags  # the case tests what it says
    got = float(apparent_volume(body, body_pose, VIEWER, params))
    ref = grid_chart_volume(verts[body.faces], params, GRID_POINTS)
    assert got == pytest.approx(ref, rel=GRID_REL_TOL)
    whole = whole_body_chart_volume(verts, body.faces, params.c)
    if must_straddle:  # the clip matters far more than the tolerance
        assert got < (1 - 5 * GRID_REL_TOL) * whole
    else:
        assert got == pytest.approx(whole, rel=1e-12)


def test_winding_number_oracle_is_sane():
    """The body-membership oracle itself: 1 inside the L, 0 in its notch and outside."""
    v, t = L_BODY.vertices, L_BODY.triangles
    lo = v.min(axis=0)
    pts = lo + np.array([[0.01, 0.01, 0.02], [0.06, 0.06, 0.02], [0.2, 0.0, 0.0], [0.01, 0.07, 0.04]])
    assert np.allclose(winding_number(pts, t), [1, 0, 0, 1], atol=1e-9)


# --------------------------------------------------------------------------------------
# 2. against trimesh's slice-and-cap, exactly, on random placements
# --------------------------------------------------------------------------------------


def test_apparent_volume_matches_sliced_trimesh_on_random_placements():
    rng = np.random.default_rng(20210531)
    param_sets = [P, ModelParams(far_units=8.0, fov_h_deg=120.0, fov_v_deg=50.0, depth_of_field=3.0)]
    bodies = [CUBE, box_body("cozmo", (0.10, 0.06, 0.07))]
    straddle_counts = np.zeros(5, dtype=int)
    kinds = {"zero": 0, "inside": 0, "clipped": 0}
    worst = 0.0
    for k in range(150):
        params = param_sets[k % 2]
        body = bodies[(k // 2) % 2]
        viewer = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)])
        # uniform on the disc of radius 0.6 m; with the near far bound (8 units = 0.35 m),
        # a ring around it
        r = 0.6 * math.sqrt(rng.uniform()) if k % 2 == 0 else rng.uniform(0.25, 0.5)
        # mostly around the field (so that many straddle a side plane), some anywhere
        b = rng.uniform(-1, 1) * (params.half_fov_h + 0.35 if k % 5 else np.pi)
        body_pose = relative_pose(viewer, r * math.cos(b), r * math.sin(b), rng.uniform(-np.pi, np.pi))
        verts = to_viewer_frame(place_body(body.vertices, body_pose), viewer, params)
        flags = straddles(verts, params)
        straddle_counts += flags
        ref = sliced_oracle(verts, body.faces, params)
        got = float(apparent_volume(body, body_pose, viewer, params))
        if ref == 0.0:
            kinds["zero"] += 1
            assert got == pytest.approx(0.0, abs=1e-12)
            continue
        kinds["clipped" if any(flags) else "inside"] += 1
        err = abs(got - ref) / ref
        worst = max(worst, err)
        assert err < 1e-9, (k, got, ref)
    # the sample exercises every plane and every path (measured: straddles per plane
    # [17 14 10 19 15], 42 empty, 66 wholly inside, 42 clipped; worst error 1.2e-11)
    assert (straddle_counts >= 8).all(), straddle_counts
    assert min(kinds.values()) >= 20, kinds


def test_non_convex_body_matches_sliced_trimesh_on_random_placements():
    """The L prism (non-convex) against the same oracle, where trimesh can cap the cuts."""
    rng = np.random.default_rng(7)
    params = ModelParams(far_units=8.0)
    compared = {"inside": 0, "clipped": 0}
    for _ in range(80):
        viewer = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)])
        r = rng.uniform(0.03, 0.45)
        b = rng.uniform(-1.2, 1.2)
        body_pose = relative_pose(viewer, r * math.cos(b), r * math.sin(b), rng.uniform(-np.pi, np.pi))
        verts = to_viewer_frame(place_body(L_BODY.vertices, body_pose), viewer, params)
        try:
            ref = sliced_oracle(verts, L_BODY.faces, params)
        except ModuleNotFoundError:  # a cut in two pieces: trimesh needs networkx to cap it
            continue
        got = float(apparent_volume(L_BODY, body_pose, viewer, params))
        if ref == 0.0:
            assert got == pytest.approx(0.0, abs=1e-12)
            continue
        compared["clipped" if any(straddles(verts, params)) else "inside"] += 1
        assert got == pytest.approx(ref, rel=1e-9)
    # measured: 7 skipped, 17 empty, 21 wholly inside, 35 clipped; worst error 2.3e-13
    assert compared["clipped"] >= 20 and compared["inside"] >= 5, compared


def test_triangle_cone_volumes_sum_to_mesh_volume():
    """The per-triangle entry point, summed over a closed mesh, is the mesh's v_p."""
    params = ModelParams(far_units=8)
    for rel in [(0.30, 0.02, 0.4), (0.25, 0.235, 0.3), (0.06, 0.005, 0.2), (0.35, 0.01, 0.5), (0.012, 0.003, 0.7)]:
        pose = relative_pose(VIEWER, *rel)
        verts = to_viewer_frame(place_body(L_BODY.vertices, pose), VIEWER, params)
        per_tri = triangle_cone_volumes(verts[L_BODY.faces], params)
        whole = mesh_chart_volumes(verts[None], L_BODY.faces, params)[0]
        assert per_tri.sum() == pytest.approx(whole, rel=1e-12, abs=1e-15)


def test_closed_form_cuts_match_the_clipping_pass():
    """cut_cone_volumes (one side plane in closed form) against triangle_cone_volumes, triangle by triangle.

    Random triangles about the field, large and small, so that every case occurs:
    inside, outside, cut by one or several side planes, beyond the far plane.
    """
    rng = np.random.default_rng(3)
    for params in [P, ModelParams(far_units=8.0, fov_h_deg=120.0, fov_v_deg=50.0, depth_of_field=3.0)]:
        centres = rng.normal(size=(6000, 1, 3)) * [3.0, 8.0, 6.0] + [0.0, 0.0, 3.0]
        for spread in (0.3, 3.0):
            tris = centres + rng.normal(size=(6000, 3, 3)) * spread
            got, ref = cut_cone_volumes(tris, params), triangle_cone_volumes(tris, params)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)


def _cubes_about_the_far_plane(params: ModelParams, rng, n: int, depth: tuple[float, float]) -> np.ndarray:
    """n cube placements (n, V, 3) in viewer frames (units), fronts in ``depth`` (units), within the side planes."""
    fronts = rng.uniform(*depth, n)
    lefts = rng.uniform(-0.4, 0.4, n) * fronts * params.unit_m * math.tan(params.half_fov_h)
    out = []
    for f, l, h in zip(fronts, lefts, rng.uniform(-np.pi, np.pi, n)):
        pose = relative_pose(VIEWER, f * params.unit_m, l, h)
        v = to_viewer_frame(place_body(CUBE.vertices, pose), VIEWER, params)
        assert np.all(np.abs(v[:, 1]) < v[:, 2] * math.tan(params.half_fov_h)), "keep the side planes out"
        out.append(v)
    return np.array(out)


def test_body_wholly_beyond_the_far_plane_has_exactly_zero_volume():
    """With the default far bound (1 m) a cube wholly beyond the far plane has v_p = 0 exactly, in both paths.

    Clipped triangle by triangle, its cones projected onto the far plane cancel only up
    to rounding (+-1e-16 units^3, of a sign that depends on the summation order); the
    quartic root of perceived value turned that into ~1e-4 of w, and the fast and the
    reference planner differed by 2e-6 in FE.  Now such placements are outside.
    """
    params = ModelParams()
    zf = params.far_units
    rng = np.random.default_rng(11)
    verts = _cubes_about_the_far_plane(params, rng, 400, (zf + 1.0, zf + 4.0))
    assert (verts[..., 2] > zf).all()
    fast = mesh_chart_volumes(verts, CUBE.faces, params)
    inside, outside = classify_placements(verts, params)
    assert outside.all() and not inside.any()
    assert (fast == 0.0).all(), np.abs(fast).max()
    # the reference path's placements (perspective.view_fields) use classify_placements too
    tris = verts[:, CUBE.faces]
    assert np.abs(triangle_cone_volumes(tris.reshape(-1, 3, 3), params).reshape(len(verts), -1).sum(axis=1)).max() < 1e-14


def test_body_straddling_the_far_plane_matches_the_clipping_oracle():
    """With the default far bound (1 m): placement_volumes (closed-form cuts) against the clipping pass, cube by cube.

    Not the cause of the old planner disagreement (that was bodies wholly beyond the
    far plane, above), but the case the fast path's plane codes must route to clipping.
    """
    params = ModelParams()
    zf = params.far_units
    rng = np.random.default_rng(12)
    half = math.sqrt(2.0) * CUBE_EDGE_M / 2.0 / params.unit_m
    verts = _cubes_about_the_far_plane(params, rng, 400, (zf - half, zf + half))
    verts = verts[(verts[..., 2].min(axis=1) < zf) & (verts[..., 2].max(axis=1) > zf)]
    assert len(verts) > 100
    fast = mesh_chart_volumes(verts, CUBE.faces, params)
    tris = verts[:, CUBE.faces].reshape(-1, 3, 3)
    oracle = _clipped_cone_volume(tris, params).reshape(len(verts), -1).sum(axis=1)
    assert (oracle > 0.0).all()
    # relative to the cube's whole chart volume: a sliver's few 1e-17 of cancellation is rounding
    whole = np.array([whole_body_chart_volume(v, CUBE.faces, params.c) for v in verts])
    assert np.abs(fast - oracle).max() <= 1e-12 * whole.min(), np.abs((fast - oracle) / whole).max()


# --------------------------------------------------------------------------------------
# 3. v_tot
# --------------------------------------------------------------------------------------

FIELD_SETTINGS = [
    {},
    dict(far_units=8.0),
    dict(fov_h_deg=120.0, fov_v_deg=90.0),
    dict(fov_h_deg=170.0, fov_v_deg=170.0, far_units=20.0),
    dict(fov_h_deg=30.0, fov_v_deg=20.0, far_units=1000.0),
    dict(fov_h_deg=150.0, fov_v_deg=10.0, depth_of_field=1.0, far_units=50.0),
]


def huge_box_around_eye(params: ModelParams) -> Body:
    """A box centred on the eye (so it goes below the floor) and well beyond the whole field."""
    th, tv = math.tan(params.half_fov_h), math.tan(params.half_fov_v)
    half = 2.0 * params.far_units * params.unit_m * max(1.0, th, tv)
    b = trimesh.creation.box(extents=(2 * half,) * 3)
    return Body("huge", np.asarray(b.vertices) + [0.0, 0.0, params.eye_height_m], np.asarray(b.faces))


@pytest.mark.parametrize("kw", FIELD_SETTINGS, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_box_containing_the_field_has_volume_v_tot(kw):
    params = ModelParams(**kw)
    box = huge_box_around_eye(params)
    v_tot = field_volume(params)
    for viewer in [np.zeros(3), np.array([0.0, 0.0, 0.7]), np.array([1.5, -2.0, -2.3])]:
        body_pose = np.array([viewer[0], viewer[1], 0.3])
        got = float(apparent_volume(box, body_pose, viewer, params))
        assert got == pytest.approx(v_tot, rel=1e-9)


@pytest.mark.parametrize("kw", FIELD_SETTINGS, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_field_volume_is_integral_of_jacobian_over_the_field(kw):
    """v_tot = int_0^zf (2 z tan h)(2 z tan v) / (c z + 1)^4 dz, by quadrature."""
    params = ModelParams(**kw)
    th, tv, c = math.tan(params.half_fov_h), math.tan(params.half_fov_v), params.c
    ref, _ = integrate.quad(lambda z: 4 * th * tv * z * z / (c * z + 1) ** 4, 0.0, params.far_units,
                            epsabs=0, epsrel=1e-13, limit=200)
    assert field_volume(params) == pytest.approx(ref, rel=1e-10)


# --------------------------------------------------------------------------------------
# 4. Stevens' law properties (Appendix A)
# --------------------------------------------------------------------------------------

FAR = ModelParams(far_units=1e6)


def on_sight_cube_volume(cz: float, edge_units: float, params: ModelParams = FAR) -> float:
    """v_p of a small cube centred on the line of sight at depth z = cz / c, via apparent_volume."""
    e = edge_units * params.unit_m
    b = trimesh.creation.box(extents=(e, e, e))
    body = Body("small", np.asarray(b.vertices) + [0.0, 0.0, params.eye_height_m], np.asarray(b.faces))
    z_m = cz / params.c * params.unit_m
    return float(apparent_volume(body, np.array([z_m, 0.0, 0.0]), np.zeros(3), params))


@pytest.mark.parametrize("cz", [0.5, 2.0, 20.0, 300.0])
def test_axis_aligned_box_in_view_has_closed_form_volume(cz):
    """det(d phi) depends on z only: an upright box [z1, z2] of face a x b has v_p = a b (w1^-3 - w2^-3) / 3c."""
    c = FAR.c
    z = cz / c
    for edges in [(0.3, 0.7, 0.5), (1.0, 1.0, 1.0), (0.2, 0.1, 0.05 * z)]:
        verts, faces = axis_box_in_view((0.01 * z, -0.02 * z, z), edges)
        got = mesh_chart_volumes(verts[None], faces, FAR)[0]
        z1, z2 = z - edges[2] / 2, z + edges[2] / 2
        ref = edges[0] * edges[1] * ((c * z1 + 1) ** -3 - (c * z2 + 1) ** -3) / (3 * c)
        assert got == pytest.approx(ref, rel=1e-9)


def test_small_cube_volume_ratio_tends_to_stevens_power_law():
    """v_p / v ~ 1/(c z + 1)^4 for a small cube at depth z, hence v_p (c z)^4 / v -> 1.

    Note: at c z = 20 the ratio v_p (cz)^4 / v is (20/21)^4 = 0.823, not within 5% of 1;
    the 5% band is reached for c z >~ 78 (checked at 100 and beyond).
    """
    edge = 0.02  # units
    v = edge**3
    czs = np.array([1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 300.0, 1000.0])
    vp = np.array([on_sight_cube_volume(cz, edge) for cz in czs])
    # the exact small-body law: v_p / v = 1/(c z + 1)^4 up to the cube's own depth spread
    assert vp * (czs + 1) ** 4 / v == pytest.approx(np.ones_like(czs), rel=1e-5)
    ratio = vp * czs**4 / v
    assert np.all(np.diff(ratio) > 0)  # monotonically approaching 1 from below
    assert np.all(ratio < 1)
    assert ratio[czs == 20.0][0] == pytest.approx((20 / 21) ** 4, rel=1e-5)
    assert np.all(np.abs(ratio[czs >= 100] - 1) < 0.05)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-50, 50),
    y=st.floats(-50, 50),
    z=st.floats(0, 1e4),
    r=st.floats(1e-6, 10),
    c=st.floats(0.01, 10),
)
def test_fronto_parallel_segment_shrinks_by_one_over_cz_plus_one(x, y, z, r, c):
    w = c * z + 1
    for d in ([r, 0, 0], [0, r, 0]):
        a = projective_chart(np.array([x, y, z]), c)
        b = projective_chart(np.array([x, y, z]) + d, c)
        assert np.allclose(b - a, np.array(d) / w, rtol=1e-9, atol=1e-12 * (1 + (abs(x) + abs(y)) / w))
        ratio = np.linalg.norm(b - a) / r
        assert ratio == pytest.approx(1 / w, rel=1e-9, abs=1e-12 * (1 + (abs(x) + abs(y)) / w / r))


def test_lateral_extent_ratio_times_cz_tends_to_one():
    """The paper's r_p / r ~ 1/(c z) concerns lateral extent: ratio * c z = cz/(cz+1) -> 1, increasing."""
    c = 0.1
    czs = np.array([1, 2, 5, 10, 20, 50, 100, 1000, 1e4])
    vals = []
    for cz in czs:
        z = cz / c
        a = projective_chart(np.array([0.3, -0.2, z]), c)
        b = projective_chart(np.array([0.3, -0.2 + 0.5, z]), c)
        vals.append(np.linalg.norm(b - a) / 0.5 * cz)
    vals = np.array(vals)
    assert vals == pytest.approx(czs / (czs + 1), rel=1e-12)
    assert np.all(np.diff(vals) > 0)
    assert abs(vals[czs == 20][0] - 1) < 0.05  # 20/21
    assert abs(vals[-1] - 1) < 1e-3


@settings(max_examples=200, deadline=None)
@given(z=st.floats(0, 1e4), r=st.floats(1e-6, 100), c=st.floats(0.01, 10))
def test_segment_along_sight_shrinks_by_product_of_scales(z, r, c):
    """Along the line of sight, (phi_z(z + r) - phi_z(z)) / r = 1/((c z + 1)(c (z + r) + 1)) exactly,

    which tends to 1/(c z + 1)^2 (not 1/(c z + 1)) as r -> 0: depth is compressed twice as fast.
    """
    a = projective_chart(np.array([0.0, 0.0, z]), c)[2]
    b = projective_chart(np.array([0.0, 0.0, z + r]), c)[2]
    exact = 1.0 / ((c * z + 1) * (c * (z + r) + 1))
    # b - a cancels: absolute error ~ eps * |b| / r
    assert (b - a) / r == pytest.approx(exact, rel=1e-6, abs=4e-16 * (abs(b) + 1) / r)


def test_segment_along_sight_tends_to_inverse_square():
    c, z = 0.1, 37.0
    for r in [1e-2, 1e-3, 1e-4]:
        a = projective_chart(np.array([0.0, 0.0, z]), c)[2]
        b = projective_chart(np.array([0.0, 0.0, z + r]), c)[2]
        assert (b - a) / r * (c * z + 1) ** 2 == pytest.approx(1.0, rel=1.1 * c * r / (c * z + 1))


@settings(max_examples=60, deadline=None)
@given(d1=st.floats(0.1, 3.0), d2=st.floats(0.1, 3.0), heading=st.floats(-np.pi, np.pi))
def test_cube_volume_decreases_with_distance_along_sight(d1, d2, heading):
    """From 0.1 m on (closer, the lower field plane clips the cube: the maximum is near 0.078 m)."""
    lo, hi = sorted((d1, d2))
    viewer = np.array([0.2, -0.1, 0.9])
    poses = np.stack([relative_pose(viewer, d, 0.0, heading) for d in (lo, hi)])
    v_lo, v_hi = apparent_volume(CUBE, poses, viewer, P)
    assert v_lo > 0 and v_hi > 0
    assert v_lo >= v_hi * (1 - 1e-12)
    if hi - lo > 1e-3:
        assert v_lo > v_hi


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0), depth=st.floats(0.15, 2.0), heading=st.floats(-np.pi, np.pi))
def test_cube_volume_decreases_with_eccentricity_at_fixed_depth(u, v, depth, heading):
    """Moving the cube sideways at a fixed front depth, out to beyond the edge of the field.

    det(d phi) depends on the front depth only, so v_p is constant while the cube is
    wholly in view and then decreases to 0 as the side plane cuts it away.
    """
    edge_left = depth * math.tan(P.half_fov_h)
    lo, hi = sorted((u, v))
    lefts = np.array([lo, hi]) * 1.3 * (edge_left + CUBE_EDGE_M)
    viewer = np.array([-0.3, 0.4, -1.0])
    poses = np.stack([relative_pose(viewer, depth, s, heading) for s in lefts])
    v_lo, v_hi = apparent_volume(CUBE, poses, viewer, P)
    assert v_lo >= v_hi - 1e-9 * v_lo  # equal volumes by different clipping paths: rounding only
    assert apparent_volume(CUBE, relative_pose(viewer, depth, 1.3 * (edge_left + CUBE_EDGE_M), heading), viewer, P) == 0


def test_cube_volume_against_bearing_at_fixed_distance():
    """At a fixed Euclidean distance, v_p as a function of bearing.

    NOT monotone decreasing: the chart's weight 1/(c z + 1)^4 depends on the front
    depth z = d cos(bearing), which shrinks as the bearing grows, so v_p grows while
    the cube is wholly in view (e.g. x2.3 at 1 m between 0 and 43 degrees) and only
    falls, to 0, once the side plane cuts it.  What is checked: mirror symmetry,
    growth while wholly in view, decrease from the peak to 0, 0 beyond the field.
    """
    viewer = np.array([0.1, 0.2, 0.3])
    for dist in (0.3, 1.0, 3.0):
        bearings = np.radians(np.linspace(0.0, 70.0, 281))
        poses = np.stack([relative_pose(viewer, dist * math.cos(b), dist * math.sin(b), b) for b in bearings])
        mirror = np.stack([relative_pose(viewer, dist * math.cos(b), -dist * math.sin(b), -b) for b in bearings])
        vp = apparent_volume(CUBE, poses, viewer, P)
        assert apparent_volume(CUBE, mirror, viewer, P) == pytest.approx(vp, rel=1e-9, abs=1e-18)
        wholly_in = np.array([
            not any(straddles(to_viewer_frame(place_body(CUBE.vertices, pose), viewer, P), P)) for pose in poses
        ]) & (vp > 0)
        n_in = int(np.argmin(wholly_in))  # first bearing that is not wholly in view
        assert n_in > 10 and wholly_in[:n_in].all()
        assert np.all(np.diff(vp[:n_in]) > 0)
        peak = int(np.argmax(vp))
        assert peak >= n_in - 1
        assert np.all(np.diff(vp[peak:]) <= 1e-15)
        assert vp[-1] == 0.0
        assert vp[peak] > 1.2 * vp[0]


# --------------------------------------------------------------------------------------
# 5. chart matrix
# --------------------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    pt=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(0, 1e4)),
    c=st.floats(1e-3, 10),
)
def test_chart_matrix_in_homogeneous_coordinates_is_the_chart(pt, c):
    m = chart_matrix(c)
    h = m @ np.array([*pt, 1.0])
    assert h[3] == pytest.approx(c * pt[2] + 1.0, rel=1e-15)
    assert np.allclose(h[:3] / h[3], projective_chart(np.array(pt), c), rtol=1e-14, atol=0)
    # and on a batch
    pts = np.array([pt, (pt[1], pt[0], 2 * pt[2]), (0.0, 0.0, 0.0)])
    hom = np.concatenate([pts, np.ones((3, 1))], axis=1) @ m.T
    assert np.allclose(hom[:, :3] / hom[:, 3:], projective_chart(pts, c), rtol=1e-14, atol=0)


def test_chart_matrix_properties():
    """Appendix A: axes preserved, the subject at the origin, identity differential at 0."""
    c = P.c
    assert np.array_equal(chart_matrix(c), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, c, 1]])
    eps = 1e-7
    jac = np.stack([(projective_chart(eps * e, c) - projective_chart(-eps * e, c)) / (2 * eps) for e in np.eye(3)], 1)
    assert np.allclose(jac, np.eye(3), atol=1e-9)
    assert np.array_equal(projective_chart(np.zeros(3), c), np.zeros(3))
