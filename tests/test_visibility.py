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
def test_batched_visibility_equals_the_plain_rule(n_agents, n_cubes):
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
