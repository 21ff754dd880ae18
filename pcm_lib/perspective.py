"""One field of consciousness: what a viewer appraises of every entity from a pose.

This is the subject's ``ComputeUncertainty`` and ``GetPerceivedValue`` of
Algorithm 2, for its own perspective and for the perspectives it attributes to
others (Model > 'Algorithm: social inference'), batched over many fields at
once: each row of a batch is one viewer at one pose in one world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .appraisal import attention, ideal_log_normaliser, perceived_value, uncertainty, view_kl, view_kl_floats
from .bodies import Body
from .geometry import bearing, floor_distance, place, projective_chart, world_to_local, wrap_angle
from .params import ModelParams
from .volume import (classify_placements, face_sums, inside_face_determinants, inside_mesh_volumes,
                     placement_volumes, reference_volume, triangle_cone_volumes)


#: Batches of pose_kl geometry a scene keeps (a few decisions' worth: every agent's batches).
GEOMETRY_MEMO_SIZE = 8
#: Placements (viewer pose, body, entity pose) a FieldMemo keeps: many ticks of one mind's fields.
PLACEMENT_MEMO_SIZE = 2048
#: Fields of fewer entities than this have their free energy summed in floats (``values_free_energy_floats``):
#: numpy adds fewer than eight terms one after the other, eight or more pairwise.
FLOAT_SUM_ENTITIES = 8


@dataclass(frozen=True, eq=False)
class Scene:
    """The entities of a run: agents first (indices 0..A-1), then objects."""

    names: tuple[str, ...]
    bodies: tuple[Body, ...]
    n_agents: int
    params: ModelParams
    v_tot: float = field(init=False)
    kl_const: float = field(init=False)  # log(Z_P s_P) of every KL (appraisal.ideal_log_normaliser)
    radii: np.ndarray = field(init=False)
    core_radii: np.ndarray = field(init=False)  # (E,) the discs that hide what is behind them
    centroids: np.ndarray = field(init=False)  # (E, 3) body-frame centroids
    groups: tuple[tuple[Body, np.ndarray], ...] = field(init=False)
    # every entity's centroid and mesh, padded to one size (repeated vertex, degenerate faces
    # of zero volume) so that placements of different bodies go through one clipping pass
    mesh_points: np.ndarray = field(init=False)  # (1 + V, E, 3) point-major: centroid, then vertices
    mesh_faces: np.ndarray = field(init=False)  # (F, 3) shared by all bodies, or (E, F, 3)
    # pose_kl's last few batches of geometry (gamma, v_p, sigma: all but the preferences) by their
    # exact inputs: a planner asked the same tree again (nobody moved) does not recompute it
    geometry_memo: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.names) != len(self.bodies):
            raise ValueError("one body per entity")
        if not 1 <= self.n_agents <= len(self.names):
            raise ValueError("a scene needs at least one agent")
        if len(set(self.names)) != len(self.names):
            raise ValueError("entity names must be unique")
        if len(self.names) < 2:
            raise ValueError("a scene needs at least two entities")
        object.__setattr__(self, "geometry_memo", {})
        object.__setattr__(self, "v_tot", float(reference_volume(self.params)))
        object.__setattr__(self, "kl_const", ideal_log_normaliser(self.params.mu0, self.params.sigma0))
        object.__setattr__(self, "radii", np.array([b.footprint_radius_m for b in self.bodies]))
        object.__setattr__(self, "core_radii", np.array([b.core_radius_m for b in self.bodies]))
        object.__setattr__(self, "centroids", np.array([b.centroid for b in self.bodies]))
        groups: dict[int, list[int]] = {}
        for i, b in enumerate(self.bodies):
            groups.setdefault(id(b), []).append(i)
        object.__setattr__(
            self, "groups", tuple((self.bodies[ix[0]], np.array(ix)) for ix in groups.values())
        )
        nv = max(len(b.vertices) for b in self.bodies)
        nf = max(len(b.faces) for b in self.bodies)
        verts = np.stack([np.concatenate([b.vertices, np.repeat(b.vertices[:1], nv - len(b.vertices), axis=0)])
                          for b in self.bodies])
        faces = np.stack([np.concatenate([b.faces, np.zeros((nf - len(b.faces), 3), dtype=b.faces.dtype)])
                          for b in self.bodies])
        if (faces == faces[0]).all():
            faces = faces[0]
        points = np.concatenate([self.centroids[:, None], verts], axis=1)
        object.__setattr__(self, "mesh_points", np.ascontiguousarray(points.transpose(1, 0, 2)))
        object.__setattr__(self, "mesh_faces", faces)

    @property
    def n_entities(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """The index of the entity called ``name``: agents first, then objects.

        Parameters
        ----------
        name : str
            An entity's name.

        Returns
        -------
        int
            Its index in every (E,)-shaped array of the run.

        Raises
        ------
        ValueError
            If no entity has that name; the message lists the entities.

        Notes
        -----
        Section 5.1 'General setting of simulations': tuples are in the order agent
        1 (the subject), agent 2, object 1, object 2.
        """
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown entity {name!r}; entities are {list(self.names)}") from None


@dataclass(frozen=True)
class FieldView:
    """Appraisal quantities of every entity in each field of a batch, (N, E) each.

    The viewer's own column is meaningless and masked by ``field_free_energy``.
    """

    viewers: np.ndarray  # (N,) entity index of each row's viewer
    v_p: np.ndarray
    gamma: np.ndarray
    sigma: np.ndarray


def view_fields(scene: Scene, viewers: np.ndarray, viewer_poses: np.ndarray, entity_poses: np.ndarray) -> FieldView:
    """v_p, gamma and sigma of each entity in each row's field.

    Parameters
    ----------
    scene : Scene
        The entities' bodies, the parameters and the reference volume v_tot.
    viewers : ndarray of int, shape (N,)
        The entity index of each row's viewer.
    viewer_poses : ndarray, shape (N, 3)
        The viewers' floor poses (x, y, theta) in metres and radians, which may
        differ from their row of ``entity_poses`` (Scb aims a field without
        moving the body).
    entity_poses : ndarray, shape (N, E, 3)
        Every entity's floor pose in each row's world, metres and radians.

    Returns
    -------
    FieldView
        ``v_p`` (N, E) in chart units^3, ``gamma`` (N, E) and ``sigma`` (N, E)
        in [0, 1]; the viewer's own column is meaningless.

    Notes
    -----
    Algorithm 2's ComputeUncertainty and the geometric part of
    GetPerceivedValue, for each field: v_p (Section 4.3, ``volume``), gamma
    (Appendix B.3) and sigma (Section 4.2.2).  gamma is taken at the chart
    image of the entity's centre (0 when the centre is behind the chart's pole,
    c z + 1 <= 0); sigma from the floor distance and the floor-plane bearing of
    the centre (docs/model.md, rows 'point where gamma is taken' and
    'eccentricity eps in zeta').  All volumes of the batch go through one
    clipping pass.
    """
    p = scene.params
    viewers = np.asarray(viewers)
    viewer_poses = np.asarray(viewer_poses, dtype=float)
    entity_poses = np.asarray(entity_poses, dtype=float)
    n, e = entity_poses.shape[:2]
    v_p = np.zeros(n * e)
    straddling, scatter = [], []
    for body, idx in scene.groups:
        rows, cols = np.nonzero(viewers[:, None] != idx[None, :])
        if rows.size == 0:
            continue
        pair = rows * e + idx[cols]
        # a planning batch repeats placements (siblings share the other's pose): do each once
        keys = np.ascontiguousarray(np.concatenate([viewer_poses[rows], entity_poses[rows, idx[cols]]], axis=1))
        _, first, back = np.unique(keys.view(np.dtype((np.void, keys.itemsize * 6))).ravel(),
                                   return_index=True, return_inverse=True)
        verts, inside, outside = _placed_meshes(body.vertices, keys[first, :3], keys[first, 3:], p)
        vol = np.zeros(first.size)
        if inside.any():
            vol[inside] = inside_mesh_volumes(verts[inside], body.faces, p)
        rest = np.flatnonzero(~(inside | outside))
        if rest.size:
            straddling.append((vol, rest, verts[rest], body.faces))
        scatter.append((pair, vol, back.ravel()))
    if straddling:
        for (vol, rest, _, _), v in zip(straddling, _straddling_volumes([(m, f) for _, _, m, f in straddling], p)):
            vol[rest] = v
    for pair, vol, back in scatter:
        v_p[pair] = vol[back]
    v_p = v_p.reshape(n, e)
    gamma, sigma = _gamma_sigma(p, viewer_poses[:, None, :], place(scene.centroids, entity_poses))
    return FieldView(viewers, v_p, gamma, sigma)


def _placed_meshes(vertices: np.ndarray, viewer_poses: np.ndarray, entity_poses: np.ndarray,
                   p: ModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh's ``vertices`` (V, 3), or each placement's (P, V, 3), at ``entity_poses`` (P, 3) seen from ``viewer_poses``.

    Returns the vertices (P, V, 3) in each viewer's frame, in units, and which
    placements lie wholly inside the field and which wholly outside
    (``classify_placements``).  Every operation is per vertex or per placement,
    so placements of several bodies in one call get their own bits.
    """
    verts = _local_vertices(vertices, viewer_poses, entity_poses, p)
    inside, outside = classify_placements(verts, p)
    return verts, inside, outside


def _local_vertices(vertices: np.ndarray, viewer_poses: np.ndarray, entity_poses: np.ndarray,
                    p: ModelParams) -> np.ndarray:
    """``world_to_local(body_vertices_world(vertices, entity_poses), viewer_poses[:, None, :], p)``, (P, V, 3).

    The same operations, each pose's cosine and sine taken once and the three
    coordinates written in place (no stacks of the points in metres).
    """
    ex, ey, et = (entity_poses[:, k : k + 1] for k in range(3))
    vx, vy, vt = (viewer_poses[:, k : k + 1] for k in range(3))
    x, y, z = vertices[..., 0], vertices[..., 1], vertices[..., 2]
    ce, se = np.cos(et), np.sin(et)
    dx = ex + ce * x - se * y - vx
    dy = ey + se * x + ce * y - vy
    cv, sv = np.cos(vt), np.sin(vt)
    out = np.empty(dx.shape + (3,))
    np.divide(z - p.eye_height_m, p.unit_m, out=out[..., 0])
    np.divide(dx * sv - dy * cv, p.unit_m, out=out[..., 1])
    np.divide(dx * cv + dy * sv, p.unit_m, out=out[..., 2])
    return out


def _straddling_volumes(placed: list[tuple[np.ndarray, np.ndarray]], p: ModelParams) -> list[np.ndarray]:
    """v_p of placements (R, V, 3) of meshes (faces (F, 3)) that straddle the field, every triangle in one clipping pass."""
    tris = [verts[:, faces].reshape(-1, 3, 3) for verts, faces in placed]
    cones = np.split(triangle_cone_volumes(np.concatenate(tris), p), np.cumsum([len(t) for t in tris])[:-1])
    return [c.reshape(-1, len(faces)).sum(axis=1) for c, (_, faces) in zip(cones, placed)]


class FieldMemo:
    """``view_fields`` and ``view_sigma`` of one scene, from placements kept by their exact inputs.

    Every quantity of a field is a function of one placement, a viewer's pose
    and an entity's body and pose: gamma and sigma of the entity's centre, and
    v_p, which is where a batch enters: a body's placements wholly inside the
    field are summed face after face when a batch holds two or more of them,
    pairwise when it holds one (``volume.face_sums``).  A placement keeps gamma,
    sigma, whether it is inside, and its v_p both ways, so a batch is built from
    what earlier batches computed and gets the bits ``view_fields`` gives it.
    An agent that did not move and saw nothing move asks for the same fields at
    the next tick, the own field after C_s's batch repeats its placements, and
    inference's sigmas (``sigma``) are those of the fields C_s weighs.  Holds the last
    ``size`` batches and the last ``placements`` placements; one per mind.
    ``store``, a dict of placements, may be shared by the memos of several
    minds of one scene (``simulation.make_minds``): a placement's entry is the same
    bits whichever batch computed it, so one mind's field of another's view
    is the other's own field when their beliefs agree.
    What it returns is shared: read it, do not write it.
    """

    def __init__(self, scene: Scene, size: int = 6, placements: int = PLACEMENT_MEMO_SIZE,
                 store: dict[bytes, list] | None = None):
        self.scene = scene
        self.size = size
        self.placements = placements
        self._kept: dict[tuple, FieldView | np.ndarray] = {}  # fields' keys have six parts, sigmas' three
        # key -> [gamma, sigma, inside (None: no v_p yet), among, alone]
        self._placed: dict[bytes, list] = {} if store is None else store
        self._group = [0] * scene.n_entities
        for g, (_, idx) in enumerate(scene.groups):
            for j in idx.tolist():
                self._group[j] = g
        self._prefix = [g.to_bytes(2, "little") for g in self._group]
        # the mesh shapes (vertex count, faces) of the bodies: every entity's vertices, by shape
        shapes: dict[tuple, list[int]] = {}
        for j, b in enumerate(scene.bodies):
            shapes.setdefault((b.vertices.shape, b.faces.tobytes()), []).append(j)
        self._shape = [0] * scene.n_entities
        self._meshes = []
        for g, idx in enumerate(shapes.values()):
            first = scene.bodies[idx[0]]
            vertices = np.zeros((scene.n_entities,) + first.vertices.shape)
            for j in idx:
                vertices[j], self._shape[j] = scene.bodies[j].vertices, g
            self._meshes.append((vertices, first.faces))

    def __call__(self, scene: Scene, viewers: np.ndarray, viewer_poses: np.ndarray,
                 entity_poses: np.ndarray) -> FieldView:
        if scene is not self.scene:
            raise ValueError("a FieldMemo serves the fields of one scene")
        viewers = np.asarray(viewers)
        viewer_poses = np.asarray(viewer_poses, dtype=float)
        entity_poses = np.asarray(entity_poses, dtype=float)
        key = (viewers.dtype.str, viewers.shape, entity_poses.shape, viewers.tobytes(), viewer_poses.tobytes(),
               entity_poses.tobytes())
        return self._batch(key, lambda: self._fields(viewers, viewer_poses, entity_poses))

    def sigma(self, viewer_poses: np.ndarray, entity_poses: np.ndarray) -> np.ndarray:
        """``view_sigma`` of the scene, kept the same way.

        Parameters
        ----------
        viewer_poses : ndarray, shape (N, 3)
            The viewers' floor poses in metres and radians.
        entity_poses : ndarray, shape (N, E, 3)
            Every entity's floor pose in each row's world.

        Returns
        -------
        ndarray, shape (N, E)
            sigma in [0, 1] (Section 4.2.2), shared with the memo: read, do not write.
        """
        viewer_poses = np.asarray(viewer_poses, dtype=float)
        entity_poses = np.asarray(entity_poses, dtype=float)
        key = (entity_poses.shape, viewer_poses.tobytes(), entity_poses.tobytes())
        return self._batch(key, lambda: np.array([en[1] for en in self._entries(None, viewer_poses, entity_poses)[1]])
                           .reshape(entity_poses.shape[:2]))

    def _batch(self, key: tuple, make):
        out = self._kept.pop(key, None)
        if out is None:
            out = make()
            if len(self._kept) >= self.size:
                self._kept.pop(next(iter(self._kept)))
        self._kept[key] = out  # the latest last
        return out

    def _fields(self, viewers: np.ndarray, viewer_poses: np.ndarray, entity_poses: np.ndarray) -> FieldView:
        """``view_fields`` of the batch, from its placements."""
        n, e = entity_poses.shape[:2]
        own = viewers.tolist()
        keys, entries = self._entries(own, viewer_poses, entity_poses)
        inside: list[set] = [set() for _ in self.scene.groups]  # the distinct placements of each body inside
        for i, (k, en) in enumerate(zip(keys, entries)):
            if en[2] and i % e != own[i // e]:
                inside[self._group[i % e]].add(k)
        v_p = [0.0 if i % e == own[i // e] else en[3] if len(inside[self._group[i % e]]) > 1 else en[4]
               for i, en in enumerate(entries)]
        shape = (n, e)
        return FieldView(viewers, np.array(v_p).reshape(shape), np.array([en[0] for en in entries]).reshape(shape),
                         np.array([en[1] for en in entries]).reshape(shape))

    def _entries(self, own: list[int] | None, viewer_poses: np.ndarray,
                 entity_poses: np.ndarray) -> tuple[list[bytes], list[list]]:
        """Every (row, entity)'s key and entry, row-major, computing those not kept (v_p off ``own``'s columns; None: no v_p)."""
        sc, placed = self.scene, self._placed
        n, e = entity_poses.shape[:2]
        vb = np.ascontiguousarray(viewer_poses).tobytes()
        eb = np.ascontiguousarray(entity_poses).tobytes()
        keys, entries = [], []
        fresh: dict[bytes, list] = {}  # the entries to make, with (row, entity) of their first pair
        solid: dict[bytes, tuple[int, int]] = {}  # the entries whose v_p is to compute
        for r in range(n):
            v = vb[24 * r : 24 * r + 24]
            for j in range(e):
                at = 24 * (r * e + j)
                k = self._prefix[j] + v + eb[at : at + 24]
                en = placed.get(k)
                if en is None:
                    en = fresh.get(k)
                    if en is None:
                        en = fresh[k] = [None, None, None, None, None, r, j]
                if own is not None and j != own[r] and en[2] is None and k not in solid:
                    solid[k] = (r, j)
                keys.append(k)
                entries.append(en)
        if fresh:
            rows, cols = np.array([en[5:] for en in fresh.values()]).T
            gamma, sigma = _centre_gamma_sigma(sc.params, viewer_poses[rows], sc.centroids[cols],
                                               entity_poses[rows, cols])
            for (k, en), g, s in zip(fresh.items(), gamma, sigma):
                en[0], en[1] = g, s
                del en[5:]
                placed[k] = en
        if solid:
            self._volumes(solid, [placed[k] for k in solid], viewer_poses, entity_poses)
        while len(placed) > self.placements:
            placed.pop(next(iter(placed)))
        return keys, entries

    def _volumes(self, solid: dict[bytes, tuple[int, int]], entries: list[list], viewer_poses: np.ndarray,
                 entity_poses: np.ndarray) -> None:
        """v_p of placements (their first (row, entity)) into their entries: inside, among, alone.

        Bodies of one mesh shape (vertex count and faces) are placed in one pass.
        """
        p = self.scene.params
        pairs = np.array(list(solid.values()))
        shape = np.array([self._shape[j] for j in pairs[:, 1].tolist()])
        straddling, filled = [], []
        for g, (vertices, faces) in enumerate(self._meshes):
            at = np.flatnonzero(shape == g) if len(self._meshes) > 1 else np.arange(len(pairs))
            if at.size == 0:
                continue
            rows, cols = pairs[at, 0], pairs[at, 1]
            verts, inside, outside = _placed_meshes(vertices[cols], viewer_poses[rows], entity_poses[rows, cols], p)
            among, alone = np.zeros(at.size), np.zeros(at.size)
            if inside.any():
                among[inside], alone[inside] = face_sums(inside_face_determinants(verts[inside], faces, p))
            rest = np.flatnonzero(~(inside | outside))
            if rest.size:
                straddling.append((verts[rest], faces))
            filled.append((at, inside, among, alone, rest))
        volumes = iter(_straddling_volumes(straddling, p) if straddling else ())
        for at, inside, among, alone, rest in filled:
            if rest.size:
                among[rest] = alone[rest] = next(volumes)
            for i, ins, a, b in zip(at.tolist(), inside.tolist(), among.tolist(), alone.tolist()):
                entries[i][2:] = [ins, a, b]


def _gamma_sigma(p: ModelParams, viewer_poses: np.ndarray, centres: np.ndarray,
                 local: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """gamma and sigma of entity centres (world, metres; ``local``: in the viewers' frames) at the viewer poses."""
    if local is None:
        local = world_to_local(centres, viewer_poses, p)
    w = p.c * local[..., 2] + 1.0
    in_chart = w > 0.0
    chart = projective_chart(np.where(in_chart[..., None], local, 0.0), p.c)
    gamma = np.where(in_chart, attention(chart[..., 0], chart[..., 1], p.attention_width_units), 0.0)
    return gamma, _sigma(p, viewer_poses, centres)


def _centre_gamma_sigma(p: ModelParams, viewer_poses: np.ndarray, centroids: np.ndarray,
                        entity_poses: np.ndarray) -> tuple[list[float], list[float]]:
    """``_gamma_sigma`` of body-frame ``centroids`` (N, 3) at ``entity_poses`` (N, 3) seen from ``viewer_poses`` (N, 3).

    The same operations as ``geometry.place``, then ``_gamma_sigma`` (``world_to_local``,
    ``projective_chart``, ``attention``, ``_sigma``), so the same bits, as two lists: a
    field memo computes a few fresh placements at a time.  Each sum, difference,
    product, quotient, comparison, maximum and clip is the IEEE operation numpy
    performs on each element, in Python floats; each of the nine other steps (the
    poses' cosines and sines, the attention's and the acuity's exp, hypot, arctan2,
    the angle's mod) is numpy's call on an array of the same values in the same
    order as the array path's (no chart of masked points), the trigonometric ones
    on views of the poses as there.
    """
    ex, ey, et = entity_poses.T
    vx, vy, vt = viewer_poses.T
    ce, se, cv, sv = (f(x).tolist() for f, x in ((np.cos, et), (np.sin, et), (np.cos, vt), (np.sin, vt)))
    unit, eye, c, width2 = p.unit_m, p.eye_height_m, p.c, p.attention_width_units ** 2
    dx, dy, chart, args = [], [], [], []
    for x, y, cx, cy, cz, v, w, ca, sa, cb, sb in zip(ex.tolist(), ey.tolist(), *centroids.T.tolist(), vx.tolist(),
                                                     vy.tolist(), ce, se, cv, sv):
        d = x + ca * cx - sa * cy - v  # place, then world_to_local
        e = y + sa * cx + ca * cy - w
        up, right, front = (cz - eye) / unit, (d * sb - e * cb) / unit, (d * cb + e * sb) / unit
        q = c * front + 1.0
        chart.append(q > 0.0)
        q = q if q > 0.0 else 1.0  # projective_chart of the chart's points; the rest are masked
        a, b = up / q, right / q
        args.append(-(a * a + b * b) / width2)  # attention
        dx.append(d)
        dy.append(e)
    gamma = [g if inside else 0.0 for g, inside in zip(np.exp(np.array(args)).tolist(), chart)]
    dist = [h / p.omega_unit for h in np.hypot(np.array(dx), np.array(dy)).tolist()]  # _sigma
    turned = [np.pi - t for t in (a - b for a, b in zip(np.arctan2(np.array(dy), np.array(dx)).tolist(), vt.tolist()))]
    scale, kappa = p.eccentricity_scale, p.kappa
    ecc = [abs(np.pi - m) * scale for m in np.mod(np.array(turned), 2 * np.pi).tolist()]  # wrap_angle, as geometry's
    sigma = []
    for d, z in zip(dist, np.exp(np.array([-kappa * x for x in ecc])).tolist()):  # uncertainty: acuity, rho
        omega = d if d >= 1e-12 or d != d else 1e-12
        r = 2.0 * z / omega
        r = r if r != r or r > 0.0 else 0.0
        sigma.append(1.0 - (r if r != r or r < 1.0 else 1.0))
    return gamma, sigma


def _sigma(p: ModelParams, viewer_poses: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """sigma of entity centres (world, metres) at the viewer poses: zeta of floor distance and bearing."""
    dist = floor_distance(viewer_poses, centres) / p.omega_unit
    ecc = np.abs(bearing(viewer_poses, centres)) * p.eccentricity_scale
    return uncertainty(dist, ecc, p.kappa)


def view_sigma(scene: Scene, viewer_poses: np.ndarray, entity_poses: np.ndarray) -> np.ndarray:
    """sigma of each entity in each row's field, (N, E): ``view_fields(...).sigma`` without the volumes.

    Parameters
    ----------
    scene : Scene
        The entities' bodies and the parameters.
    viewer_poses : ndarray, shape (N, 3)
        The viewers' floor poses in metres and radians.
    entity_poses : ndarray, shape (N, E, 3)
        Every entity's floor pose in each row's world.

    Returns
    -------
    ndarray, shape (N, E)
        sigma in [0, 1] of each entity's centre in each row's field.

    Notes
    -----
    Section 4.2.2 'Uncertainty with respect to sensory evidence and epistemic
    drives'.  What inference reads of a field (c_{s,a,e}, Appendix B.4) needs
    no v_p and no gamma.
    """
    viewer_poses = np.asarray(viewer_poses, dtype=float)
    centres = place(scene.centroids, np.asarray(entity_poses, dtype=float))
    return _sigma(scene.params, viewer_poses[:, None, :], centres)


@dataclass(frozen=True, eq=False)
class PoseTable:
    """Poses named by id, for batches of D_KL summands that name their poses by id.

    A planning tree's summands reuse a few poses many times: each pose's frame,
    the mesh of the entity standing there (world metres, heights already in the
    viewer's units) and P's part of the KL are computed once per table.
    """

    scene: Scene
    frame: np.ndarray  # (5, P): x, y, theta, cos theta, sin theta
    mesh: np.ndarray  # (3, 1 + V, P): x, y (metres), up (units) of the entity's centroid, then vertices
    entity: np.ndarray  # (P,) the entity at each pose
    kl_const: float  # log(Z_P s_P) of the KL to the ideal state (appraisal.ideal_log_normaliser)


def pose_table(scene: Scene, frame: np.ndarray, entities: np.ndarray) -> PoseTable:
    """The table of poses ``frame`` (5, P): x, y, theta, cos theta, sin theta; ``entities[i]`` at pose i.

    Parameters
    ----------
    scene : Scene
        The entities' bodies and the parameters.
    frame : ndarray, shape (5, P)
        P floor poses as rows x, y (metres), theta (radians), cos theta, sin theta.
    entities : ndarray of int, shape (P,)
        The entity standing at each pose.

    Returns
    -------
    PoseTable
        Each pose's frame, the mesh of its entity placed there (x, y in metres,
        up in the viewer's units) and P's part of the KL (``kl_const``).

    Notes
    -----
    The poses of a planning tree (Algorithm 6; Appendix B.7.5 'More
    sophisticated case'), computed once so that ``pose_kl`` names them by id.
    """
    p = scene.params
    x, y, _, cos_t, sin_t = frame
    px, py, pz = scene.mesh_points.transpose(2, 0, 1).take(entities, axis=2)  # body frames (1 + V, P)
    mesh = np.empty((3,) + px.shape)
    np.subtract(x + cos_t * px, sin_t * py, out=mesh[0])  # as geometry.place
    np.add(y + sin_t * px, cos_t * py, out=mesh[1])
    np.divide(pz - p.eye_height_m, p.unit_m, out=mesh[2])  # as world_to_local
    return PoseTable(scene, frame, mesh, np.asarray(entities), scene.kl_const)


def pose_kl(table: PoseTable, viewers: np.ndarray, at: np.ndarray, prefs: np.ndarray,
            aim: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """D_KL(Q(.|mu_e, sigma_e) || P) of one summand per row, (Q,), poses by id in ``table``.

    Parameters
    ----------
    table : PoseTable
        The poses the rows name.
    viewers : ndarray of int, shape (Q,)
        The pose id of each row's viewer.
    at : ndarray of int, shape (Q,)
        The pose id of each row's entity.
    prefs : ndarray, shape (Q,)
        The viewer's preference p_{s,viewer,e} for the entity, in [0, 1].
    aim : tuple of two int ndarrays of equal length, or None, optional
        (rows, target pose ids): those rows' viewers turned to face their targets
        (Scb, ``problem.aim_at``).

    Returns
    -------
    ndarray, shape (Q,)
        D_KL in nats of each summand.

    Notes
    -----
    The summand of the cost of Section 4.4.2 'Action selection steps' and
    Appendix B.7.3 'Intermediary case', D_KL(Q(.|mu_{a,psi_a(m),p_{s,a,.}}(e),
    sigma_{a,psi_a(m)}(e)) || P): the quantities of ``view_fields`` and
    ``field_free_energy``, every body in one pass, coordinates as planes (xyz,
    point, row) so that numpy loops over rows.  Scb is that of Situation 3.
    """
    scene = table.scene
    p = scene.params
    key = b"|".join(np.ascontiguousarray(a).tobytes() for a in (
        table.frame, table.entity, viewers, at, *(aim if aim is not None else ())))
    geometry = scene.geometry_memo.pop(key, None)
    if geometry is None:
        geometry = _pose_geometry(table, viewers, at, aim)
        if len(scene.geometry_memo) >= GEOMETRY_MEMO_SIZE:
            try:  # the oldest out (another thread of a shared scene may be doing the same)
                scene.geometry_memo.pop(next(iter(scene.geometry_memo)), None)
            except (RuntimeError, StopIteration):
                pass
    scene.geometry_memo[key] = geometry
    gamma, v_p, sigma = geometry
    mu = perceived_value(prefs, gamma, v_p, scene.v_tot, p.q_n)
    return view_kl(mu, sigma, p.mu0, p.sigma0, p.variance_floor, table.kl_const)


def _pose_geometry(table: PoseTable, viewers: np.ndarray, at: np.ndarray,
                   aim: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """gamma, v_p and sigma of ``pose_kl``'s rows: everything of a summand but the preference."""
    scene = table.scene
    p = scene.params
    x, y, theta, cos_t, sin_t = f = table.frame.take(viewers, axis=1)
    if aim is not None and aim[0].size:
        rows, target = aim
        to = table.frame[:2].take(target, axis=1)
        turned = np.arctan2(to[1] - y[rows], to[0] - x[rows])
        f[2:, rows] = turned, np.cos(turned), np.sin(turned)
    m = table.mesh.take(at, axis=2)  # (3, 1 + V, Q)
    dx, dy = m[0] - x, m[1] - y
    local = np.empty_like(m)  # the viewer's frame: up, right, front (units), as world_to_local
    local[0] = m[2]
    np.divide(dx * sin_t - dy * cos_t, p.unit_m, out=local[1])
    np.divide(dx * cos_t + dy * sin_t, p.unit_m, out=local[2])
    # gamma and sigma of the centroid, as _gamma_sigma (the chart divides by w = c front + 1)
    up, right, front = local[:, 0]
    w = p.c * front + 1.0
    in_chart = w > 0.0
    w = np.where(in_chart, w, 1.0)
    gamma = np.where(in_chart, attention(up / w, right / w, p.attention_width_units), 0.0)
    dist = np.hypot(dx[0], dy[0]) / p.omega_unit
    ecc = np.abs(wrap_angle(np.arctan2(dy[0], dx[0]) - theta)) * p.eccentricity_scale  # as geometry.bearing
    sigma = uncertainty(dist, ecc, p.kappa)
    faces = scene.mesh_faces if scene.mesh_faces.ndim == 2 else scene.mesh_faces[table.entity.take(at)]
    v_p = placement_volumes(local[:, 1:], faces, p)
    return gamma, v_p, sigma


def field_values(scene: Scene, view: FieldView, prefs: np.ndarray) -> np.ndarray:
    """mu of every entity, (N, E), from each row's preferences (N, E) or (E,).

    Parameters
    ----------
    scene : Scene
        Gives v_tot and q_n.
    view : FieldView
        The fields' v_p and gamma, (N, E) each (``view_fields``).
    prefs : ndarray, shape (N, E) or (E,)
        The preferences p_{s,viewer,e} each row's viewer is given, in [0, 1].

    Returns
    -------
    ndarray, shape (N, E)
        The perceived values mu (``appraisal.perceived_value``).

    Notes
    -----
    Section 4.3 'Perceived value and basic cost function' and Appendix B.5.1:
    mu_{s,psi_s,q_s}(X_e) in each field.
    """
    return perceived_value(np.asarray(prefs, dtype=float), view.gamma, view.v_p, scene.v_tot, scene.params.q_n)


def field_free_energy(scene: Scene, view: FieldView, prefs: np.ndarray) -> np.ndarray:
    """sum_{e != viewer} alpha_e D_KL(Q(.|mu_e, sigma_e) || P), alpha_e = 1/(|E|-1).

    Parameters
    ----------
    scene : Scene
        Gives the number of entities |E|, P and the variance floor.
    view : FieldView
        The fields, (N, E) each (``view_fields``).
    prefs : ndarray, shape (N, E) or (E,)
        p_{s,viewer,.} per row: the preferences the subject attributes to each
        row's viewer.

    Returns
    -------
    ndarray, shape (N,)
        The per-perspective term of the cost, in nats.

    Notes
    -----
    Section 4.4.2 'Action selection steps' and Appendix B.7.3 'Intermediary
    case': the cost is a weighted mean over agents b of

        sum_{e != b} alpha_e D_KL(Q(.|mu_{b,psi_b,p_{s,b,.}}(X_e), sigma_{b,psi_b}(X_e)) || P),

    alpha_e = 1 / (|E| - 1); this is that term for each row's field.
    """
    return values_free_energy(scene, view, field_values(scene, view, prefs))


def values_free_energy(scene: Scene, view: FieldView, mu: np.ndarray) -> np.ndarray:
    """``field_free_energy`` of perceived values ``mu`` (N, E) already taken (``field_values``).

    Parameters
    ----------
    scene : Scene
        Gives |E|, P (``Scene.kl_const``) and the variance floor.
    view : FieldView
        The fields, (N, E) each: their sigma and viewers.
    mu : ndarray, shape (N, E)
        The perceived values of the fields, from the preferences of their viewers.

    Returns
    -------
    ndarray, shape (N,)
        sum_{e != viewer} alpha_e D_KL(Q(.|mu_e, sigma_e) || P), in nats.

    Notes
    -----
    Section 4.4.2 'Action selection steps' and Appendix B.7.3: a subject's
    own field gives both its mu (emotions, Appendix B.6) and its term of C_s.
    """
    p = scene.params
    kl = view_kl(mu, view.sigma, p.mu0, p.sigma0, p.variance_floor, scene.kl_const)
    own = view.viewers[:, None] == np.arange(scene.n_entities)[None, :]
    return np.where(own, 0.0, kl).sum(axis=1) / (scene.n_entities - 1)


def values_free_energy_floats(scene: Scene, view: FieldView, mu: np.ndarray) -> np.ndarray:
    """``values_free_energy`` of a few small fields in Python floats: the same bits, a few calls instead of fifty.

    Parameters
    ----------
    scene : Scene
        The entities, P and the variance floor, as ``values_free_energy`` reads them.
    view : FieldView
        The fields' sigma (N, E) and viewers (N,).
    mu : ndarray, shape (N, E)
        Their perceived values.

    Returns
    -------
    ndarray, shape (N,)
        ``values_free_energy(scene, view, mu)``, bit for bit.

    Notes
    -----
    Section 4.4.2 and Appendix B.7.3, as ``values_free_energy``: each summand is
    ``appraisal.view_kl_floats`` of the row-major values (``view_kl``'s bits), the
    viewer's own summand 0, and each row's sum runs from 0 over its entities in
    order, as numpy sums a row of fewer than ``FLOAT_SUM_ENTITIES`` terms; wider
    fields go to ``values_free_energy``.
    """
    e = scene.n_entities
    if e >= FLOAT_SUM_ENTITIES:
        return values_free_energy(scene, view, mu)
    p = scene.params
    kl = view_kl_floats(np.asarray(mu, dtype=float).ravel().tolist(), np.asarray(view.sigma, dtype=float).ravel().tolist(),
                        p.mu0, p.sigma0, p.variance_floor, scene.kl_const)
    out = []
    for r, viewer in enumerate(np.asarray(view.viewers).tolist()):
        total = 0.0
        for j, term in enumerate(kl[r * e : r * e + e]):
            total = total + (0.0 if j == viewer else term)
        out.append(total / (e - 1))
    return np.array(out)


def field_free_energy_floats(scene: Scene, view: FieldView, prefs: np.ndarray) -> np.ndarray:
    """``field_free_energy`` with its sums in floats (``values_free_energy_floats``): the same bits.

    Parameters
    ----------
    scene : Scene
        As for ``field_free_energy``.
    view : FieldView
        The fields, (N, E) each.
    prefs : ndarray, shape (N, E) or (E,)
        p_{s,viewer,.} per row.

    Returns
    -------
    ndarray, shape (N,)
        ``field_free_energy(scene, view, prefs)``, bit for bit.

    Notes
    -----
    Section 4.4.2 and Appendix B.7.3, as ``field_free_energy``: ``field_values``, then
    ``values_free_energy_floats``.
    """
    return values_free_energy_floats(scene, view, field_values(scene, view, prefs))
