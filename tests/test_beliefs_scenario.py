"""Beliefs attributed to others (the false-belief mechanism), scenarios and the in-process run."""

import math
import tomllib

import numpy as np
import pytest

from pcm_lib.beliefs import Beliefs, Sighting
from pcm_lib.params import ModelParams
from pcm_lib.scenario import BUILTIN, ScenarioError, build, builtin_path, draw_layout, load_scenario, parse_scenario
from pcm_lib.simulation import run, tick_metrics

P = ModelParams()
KINDS = (None, None, "cube", "cube")


def scene_poses():
    # subject at the origin facing +x, the other at (0.7, 0) facing it, cubes in front of both
    return np.array([[0, 0, 0], [0.7, 0, math.pi], [0.35, 0.15, 0], [0.35, -0.15, 0]], dtype=float)


def swapped(poses):
    out = poses.copy()
    out[[2, 3], :2] = out[[3, 2], :2]
    return out


def test_attributed_world_follows_what_the_other_witnesses():
    poses = scene_poses()
    b = Beliefs.initial(0, 2, KINDS, poses)
    b.update(poses[0], [Sighting(poses[e], e, KINDS[e]) for e in (1, 2, 3)], 0, P)
    after = swapped(poses)
    b.update(after[0], [Sighting(after[e], e, KINDS[e]) for e in (1, 2, 3)], 1, P)
    np.testing.assert_allclose(b.own.poses[2:], after[2:])
    np.testing.assert_allclose(b.attributed[1].poses[2:], after[2:])  # the other saw it too: true belief


def test_other_turned_away_keeps_a_false_belief():
    poses = scene_poses()
    b = Beliefs.initial(0, 2, KINDS, poses)
    b.update(poses[0], [Sighting(poses[e], e, KINDS[e]) for e in (1, 2, 3)], 0, P)
    away = poses.copy()
    away[1, 2] = 0.0  # the other now faces away from the cubes
    b.update(away[0], [Sighting(away[e], e, KINDS[e]) for e in (1, 2, 3)], 1, P)
    after = swapped(away)
    b.update(after[0], [Sighting(after[e], e, KINDS[e]) for e in (1, 2, 3)], 2, P)
    np.testing.assert_allclose(b.own.poses[2:], after[2:])
    np.testing.assert_allclose(b.attributed[1].poses[2:], poses[2:])  # not witnessed: unchanged
    back = after.copy()
    back[1] = poses[1]  # the other turns back and sees two identical cubes where it expects them
    b.update(back[0], [Sighting(back[e], e, KINDS[e]) for e in (1, 2, 3)], 3, P)
    np.testing.assert_allclose(b.attributed[1].poses[2:], poses[2:])  # still false: look-alikes
    np.testing.assert_allclose(b.own.poses[2:], after[2:])


def test_anonymous_lookalikes_are_associated_by_position():
    poses = scene_poses()
    b = Beliefs.initial(0, 2, KINDS, poses)
    moved = poses.copy()
    moved[2, :2] += 0.02
    b.update(poses[0], [Sighting(moved[3], None, "cube", 7), Sighting(moved[2], None, "cube", 8)], 0, P)
    np.testing.assert_allclose(b.own.poses[2:], moved[2:])
    assert b.tracks == {7: 3, 8: 2}
    far = moved.copy()
    far[2, :2] = moved[3, :2] + 0.3  # along a kept track, identity holds however far it moves
    b.update(poses[0], [Sighting(far[3], None, "cube", 7), Sighting(far[2], None, "cube", 8)], 1, P)
    np.testing.assert_allclose(b.own.poses[2:], far[2:])


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_scenarios_build_every_condition(name):
    sc = load_scenario(name)
    for cond in sc.conditions:
        setup = build(sc, cond)
        poses = draw_layout(sc, setup.scene, np.random.default_rng(0))
        assert poses.shape == (setup.scene.n_entities, 3)


def test_conditions_carry_the_paper_parameters():
    s1 = load_scenario("situation1")
    assert [build(s1, c).specs[0].dp for c in ("dp1", "dp2", "dp3")] == [1, 2, 3]
    s3 = load_scenario("situation3")
    sad = build(s3, "sad").specs[0]
    assert sad.scb and sad.pred and sad.im[0, 1] == pytest.approx(12.5 / 13.5)
    assert not build(s3, "def").specs[0].scb
    s2 = load_scenario("situation2")
    assert build(s2, "tom").specs[0].ip[0, 1] == pytest.approx(0.075 / 1.075)
    s4 = build(load_scenario("situation4"), "fb")
    assert {ev.action for ev in s4.events} >= {"swap", "reset", "turn", "hold"}


def bad(mutate):
    data = tomllib.loads(builtin_path("situation1").read_text())
    mutate(data)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, "bad.toml")
    return str(err.value)


def test_bad_scenarios_name_the_field_and_the_problem():
    msg = bad(lambda d: d["agents"][0].__setitem__("prefs", [[0.5, 0.5, 1.5, 0.1], [0.5] * 4]))
    assert "agents.agent1.prefs[0][2]" in msg and "outside" in msg
    msg = bad(lambda d: d["agents"][0].__setitem__("dp", 0))
    assert "agents.0.dp" in msg
    msg = bad(lambda d: d["layout"][1].__setitem__("relative_to", "nobody"))
    assert "layout[1].relative_to" in msg
    msg = bad(lambda d: d.__setitem__("params", {"fov_h_deg": 400}))
    assert "fov_h_deg" in msg
    msg = bad(lambda d: d.__setitem__("colour", "blue"))
    assert "colour" in msg


def test_unreadable_scenario_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("name = [unclosed")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario(tmp_path / "missing.toml")


def test_in_process_run_is_reproducible_and_moves():
    sc = load_scenario("situation1")
    setup = build(sc, "dp2")
    setup = setup.model_copy(update={"iterations": 12})
    init = draw_layout(sc, setup.scene, np.random.default_rng(3))
    a = run(setup, init, seed=5)
    b = run(setup, init, seed=5)
    assert all(np.array_equal(x.poses, y.poses) for x, y in zip(a, b))
    assert all(d.move_name == "stay" for r in a[:3] for d in r.decisions)  # held for 3 iterations
    assert not np.allclose(a[-1].poses[0], init[0])
    m = tick_metrics(setup, a[-1])
    assert set(m) >= {"fe", "valence", "aa_move_cube1", "aa_look_cube1", "ja_cube1"}


@pytest.mark.parametrize("condition", ["tb", "fb"])
def test_situation4_false_belief_arises_only_when_the_swap_is_not_seen(condition, monkeypatch):
    """End to end: after the swap, the other's own map, and the map the subject attributes to it,
    are true in 'tb' and swapped in 'fb'; the subject's own map is true in both."""
    import pcm_lib.simulation as simulation

    sc = load_scenario("situation4")
    made = {}
    real = simulation.make_minds
    monkeypatch.setattr(simulation, "make_minds", lambda *a, **k: made.setdefault("minds", real(*a, **k)))
    for seed in range(3):
        made.clear()
        setup = build(sc, condition).model_copy(update={"iterations": 33})
        recs = run(setup, draw_layout(sc, setup.scene, np.random.default_rng(seed)), seed)
        subject, other = made["minds"]
        truth = recs[-1].poses[2:, :2]
        expected = truth if condition == "tb" else truth[::-1]
        np.testing.assert_allclose(subject.beliefs.own.poses[2:, :2], truth, atol=1e-9)
        np.testing.assert_allclose(other.beliefs.own.poses[2:, :2], expected, atol=1e-9)
        np.testing.assert_allclose(subject.beliefs.attributed[1].poses[2:, :2], expected, atol=1e-9)
