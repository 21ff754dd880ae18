"""What an observer can see: the rule the perception service applies to ground truth.

An entity is seen when its centre is inside the observer's field (horizontal
aperture and range, ``beliefs.in_field``) and the line of sight from the eye to
that centre crosses no other body's footprint core.  Look-alike entities keep
their identity only while continuously seen; re-acquired, they are reported by
kind alone (Situation 4).  What is not seen is not reported at all.
"""

from __future__ import annotations

import numpy as np

from .beliefs import Sighting, in_field
from .perspective import Scene


def _segment_hits_disc(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float) -> bool:
    ab = b - a
    t = np.clip(np.dot(centre - a, ab) / max(np.dot(ab, ab), 1e-18), 0.0, 1.0)
    return bool(np.linalg.norm(a + t * ab - centre) < radius)


def visible(scene: Scene, poses: np.ndarray, observer: int) -> np.ndarray:
    """(E,) bool: which entities the observer sees now (never itself)."""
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


def sightings(scene: Scene, poses: np.ndarray, observer: int, seen_before: np.ndarray,
              kinds: tuple[str | None, ...]) -> tuple[list[Sighting], np.ndarray]:
    """The observer's sightings now, and the new ``seen_before`` mask to carry."""
    now = visible(scene, poses, observer)
    out = []
    for e in np.flatnonzero(now):
        tracked = kinds[e] is None or bool(seen_before[e])
        out.append(Sighting(np.array(poses[e], dtype=float), int(e) if tracked else None, kinds[e]))
    return out, now
