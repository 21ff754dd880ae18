"""What an observer can see: the rule the perception service applies to ground truth.

An entity is seen when its centre is inside the observer's field (horizontal
aperture and range, ``beliefs.in_field``) and the line of sight from the eye to
that centre crosses no other body's footprint core.  Look-alike entities are
reported by kind and a track id that lasts while they stay in view; the
observer has to infer which is which (Situation 4).  What is not seen is not
reported at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .beliefs import Sighting, in_field
from .perspective import Scene

#: How near (metres, per metre of sight line) a line of sight may pass a core's rim for ``visible``
#: to leave the call to the plain test: far above the rounding of either way of computing it.
OCCLUSION_MARGIN_M = 1e-9


def _segment_hits_disc(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    ab = b - a
    t = np.clip(np.dot(centre - a, ab) / max(np.dot(ab, ab), 1e-18), 0.0, 1.0)
    return bool(np.linalg.norm(a + t * ab - centre) < radius)


def visible(scene: Scene, poses: np.ndarray, observer: int) -> np.ndarray:
    """(E,) bool: which entities the observer sees now (never itself).

    Parameters
    ----------
    scene : Scene
        The bodies (their footprint cores) and the model parameters.
    poses : ndarray, shape (n_entities, 3)
        True floor poses (x, y, theta) of every entity, in metres and radians.
    observer : int
        The index of the observing agent.

    Returns
    -------
    ndarray of bool, shape (n_entities,)
        True for each entity whose centre is in the observer's field
        (``beliefs.in_field``) with no other body's footprint core on the line
        of sight from the eye.

    Notes
    -----
    What an agent witnesses, for Algorithm 3's correctPredictions: an open
    choice (docs/model.md, row 'what an agent witnesses').  Each line of sight
    against each other body in floats (a handful of lines and bodies); a line
    passing a core's rim closer than ``OCCLUSION_MARGIN_M`` is decided by the
    plain test (``visible_reference``), so both give the same answer.
    """
    poses = np.asarray(poses, dtype=float)
    n = scene.n_entities
    out = np.asarray(in_field(poses[observer], poses[:, :2], scene.params), dtype=bool)
    out[observer] = False
    if n < 3 or not out.any():
        return out
    xy = poses[:, :2].tolist()
    ex, ey = xy[observer]
    radii = scene.core_radii.tolist()
    for e in np.flatnonzero(out).tolist():
        bx, by = xy[e][0] - ex, xy[e][1] - ey  # the line of sight
        ab2 = bx * bx + by * by
        den, margin = max(ab2, 1e-18), OCCLUSION_MARGIN_M * (1.0 + math.sqrt(ab2))
        hidden, close = False, []
        for o in range(n):
            if o == observer or o == e:
                continue
            cx, cy = xy[o][0] - ex, xy[o][1] - ey
            t = min(max((bx * cx + by * cy) / den, 0.0), 1.0)
            miss = math.hypot(t * bx - cx, t * by - cy) - radii[o]
            if abs(miss) <= margin:  # too close to call: the plain test
                close.append(o)
            elif miss < 0.0:
                hidden = True
                break
        if not hidden:
            hidden = any(_segment_hits_disc(poses[observer, :2], poses[e, :2], poses[o, :2],
                                            scene.bodies[o].core_radius_m) for o in close)
        out[e] = not hidden
    return out


def visible_reference(scene: Scene, poses: np.ndarray, observer: int) -> np.ndarray:
    """``visible`` entity by entity and body by body: the plain rule, the oracle of ``visible``.

    Parameters
    ----------
    scene : Scene
        As for ``visible``.
    poses : ndarray, shape (n_entities, 3)
        The true poses, as for ``visible``.
    observer : int
        The observer, as for ``visible``.

    Returns
    -------
    ndarray of bool, shape (n_entities,)
        What ``visible`` returns.

    Notes
    -----
    What an agent witnesses, for Algorithm 3's correctPredictions
    (docs/model.md, row 'what an agent witnesses'), one line of sight and one
    body at a time.
    """
    poses = np.asarray(poses, dtype=float)
    n = scene.n_entities
    out = np.zeros(n, dtype=bool)
    eye = poses[observer, :2]
    for e in range(n):
        if e == observer or not bool(in_field(poses[observer], poses[e, :2][None], scene.params)[0]):
            continue
        hidden = any(
            _segment_hits_disc(eye, poses[e, :2], poses[o, :2], scene.bodies[o].core_radius_m)
            for o in range(n)
            if o not in (observer, e)
        )
        out[e] = not hidden
    return out


@dataclass
class Tracks:
    """An observer's tracking state: what it saw last tick and the track id of each look-alike."""

    seen: np.ndarray  # (E,) bool
    ids: np.ndarray  # (E,) int, -1 when not tracked
    next_id: int = 0
    # the last ``visible`` of ``sightings``: (scene, observer, poses as bytes, visible); poses equal bit
    # for bit see the same (agents that stayed and a world without events)
    last_view: tuple | None = field(default=None, compare=False, repr=False)

    @classmethod
    def new(cls, n_entities: int) -> "Tracks":
        """No entity seen yet and no track: the state before an observer's first tick.

        Parameters
        ----------
        n_entities : int
            The number of entities E.

        Returns
        -------
        Tracks
            ``seen`` (E,) all False, ``ids`` (E,) all -1, ``next_id`` 0.

        Notes
        -----
        The tracks of look-alikes of Situation 4 (docs/model.md, row 'look-alikes').
        """
        return cls(np.zeros(n_entities, dtype=bool), np.full(n_entities, -1))


def sightings(scene: Scene, poses: np.ndarray, observer: int, tracks: Tracks,
              kinds: tuple[str | None, ...]) -> list[Sighting]:
    """The observer's sightings now; ``tracks`` is carried from tick to tick.

    Parameters
    ----------
    scene : Scene
        The bodies and the model parameters.
    poses : ndarray, shape (n_entities, 3)
        True floor poses of every entity, in metres and radians.
    observer : int
        The index of the observing agent.
    tracks : Tracks
        The observer's tracking state, updated in place.
    kinds : tuple of (str or None), length n_entities
        The look-alike class of each entity, None for a distinguishable one.

    Returns
    -------
    list of Sighting
        One per visible entity: a distinguishable one with its identity and
        pose, a look-alike with its kind, pose and track id only.

    Notes
    -----
    Situation 4: 'the two cubes were made indistinguishable by the agents
    except based on their locations'.  The id is kept while the entity stays in
    view and renewed when it is re-acquired (docs/model.md, row 'look-alikes').
    Poses equal bit for bit to the observer's last ones reuse its last
    ``visible`` (``Tracks.last_view``).
    """
    poses = np.asarray(poses, dtype=float)
    raw = poses.tobytes()
    last = tracks.last_view
    if last is not None and last[0] is scene and last[1] == observer and last[2] == raw:
        now = last[3].copy()
    else:
        now = visible(scene, poses, observer)
        tracks.last_view = (scene, observer, raw, now.copy())
    out = []
    seen, ids = tracks.seen.tolist(), tracks.ids.tolist()
    for e, visible_now in enumerate(now.tolist()):
        if not visible_now:
            ids[e] = -1
            continue
        pose = poses[e].copy()
        if kinds[e] is None:
            out.append(Sighting(pose, e))
            continue
        if not seen[e] or ids[e] < 0:
            ids[e] = tracks.next_id
            tracks.next_id += 1
        out.append(Sighting(pose, None, kinds[e], ids[e]))
    tracks.ids = np.array(ids, dtype=tracks.ids.dtype)
    tracks.seen = now
    return out
