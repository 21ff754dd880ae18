"""What an observer sees: the batched rule against the plain one, entity by entity."""

import numpy as np
import pytest

from pcm_lib.bodies import cozmo_body, cube_body
from pcm_lib.params import ModelParams
from pcm_lib.perspective import Scene
from pcm_lib.visibility import visible, visible_reference

ROBOT, CUBE = cozmo_body(), cube_body()


def _scene(n_agents: int, n_cubes: int, far_units: float = 23.0) -> Scene:
    names = tuple(f"agent{i + 1}" for i in range(n_agents)) + tuple(f"cube{i + 1}" for i in range(n_cubes))
    return Scene(names, (ROBOT,) * n_agents + (CUBE,) * n_cubes, n_agents, ModelParams(far_units=far_units))


@pytest.mark.parametrize("n_agents,n_cubes", [(1, 1), (2, 2), (3, 4), (5, 6)])
def test_visibility_equals_the_plain_rule(n_agents, n_cubes):
    scene = _scene(n_agents, n_cubes)
    rng = np.random.default_rng(10 * n_agents + n_cubes)
    hidden = 0
    for _ in range(300):
        poses = np.column_stack([rng.uniform(-0.4, 0.4, (scene.n_entities, 2)),
                                 rng.uniform(-np.pi, np.pi, scene.n_entities)])
        for observer in range(n_agents):
            ref = visible_reference(scene, poses, observer)
            np.testing.assert_array_equal(visible(scene, poses, observer), ref)
            hidden += int((~ref).sum())
    assert hidden > 0


def test_a_line_of_sight_grazing_a_core_is_decided_as_the_plain_rule_decides():
    """Bodies placed so that the sight line passes a core's rim within rounding: the plain test decides."""
    scene = _scene(1, 2)
    r = scene.core_radii[1]
    seen = set()
    for offset in np.concatenate([[0.0], np.ldexp(1.0, np.arange(-60, -20)), -np.ldexp(1.0, np.arange(-60, -20))]):
        poses = np.array([[0.0, 0.0, 0.0], [0.2, r + offset, 0.0], [0.4, 0.0, 0.0]])
        ref = visible_reference(scene, poses, 0)
        np.testing.assert_array_equal(visible(scene, poses, 0), ref)
        seen.add(bool(ref[2]))
    assert seen == {True, False}  # both sides of the rim were met


def test_sightings_of_repeated_poses_reuse_the_last_view_and_equal_fresh_ones():
    """A run of poses that often repeat: sightings with the tracks' last view equal those computed afresh."""
    from pcm_lib.visibility import Tracks, sightings

    scene = _scene(2, 3)
    kinds = (None, None, "cube", "cube", None)
    rng = np.random.default_rng(5)
    kept, fresh = Tracks.new(scene.n_entities), Tracks.new(scene.n_entities)
    poses = np.zeros((scene.n_entities, 3))
    reused = 0
    for _ in range(200):
        if rng.random() < 0.4:
            poses = np.column_stack([rng.uniform(-0.4, 0.4, (scene.n_entities, 2)),
                                     rng.uniform(-np.pi, np.pi, scene.n_entities)])
        observer = int(rng.integers(2)) if rng.random() < 0.1 else 0
        reused += kept.last_view is not None and kept.last_view[2] == poses.tobytes() and kept.last_view[1] == observer
        fresh.last_view = None
        got, want = (sightings(scene, poses, observer, t, kinds) for t in (kept, fresh))
        assert [(s.entity, s.kind, s.track, s.pose.tobytes()) for s in got] == \
               [(s.entity, s.kind, s.track, s.pose.tobytes()) for s in want]
        assert (kept.seen == fresh.seen).all() and (kept.ids == fresh.ids).all() and kept.next_id == fresh.next_id
    assert reused > 50


def test_in_field_is_the_bearing_and_distance_test_of_geometry():
    from pcm_lib.beliefs import in_field
    from pcm_lib.geometry import bearing, floor_distance

    p = ModelParams(far_units=5.0)
    rng = np.random.default_rng(9)
    viewers = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.uniform(-4, 4, 500)])
    targets = rng.uniform(-1, 1, (500, 7, 2))
    want = ((np.abs(bearing(viewers[:, None], targets)) <= p.half_fov_h)
            & (floor_distance(viewers[:, None], targets) / p.unit_m <= p.far_units))
    got = in_field(viewers[:, None], targets, p)
    np.testing.assert_array_equal(got, want)
    assert want.any() and not want.all()
