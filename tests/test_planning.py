"""Planning: the fast planner against the node-by-node reference, and the drives of dp = 1."""

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from pcm_lib.beliefs import in_field
from pcm_lib.bodies import Body, cozmo_body, cube_body
from pcm_lib.influence import normalise_rows
from pcm_lib.metrics import aa_move
from pcm_lib.mind import AgentSpec, Mind
from pcm_lib.moves import MoveSet
from pcm_lib.params import ModelParams
from pcm_lib.perspective import Scene
from pcm_lib.planning import PlanningProblem, plan_fast, plan_reference, replay_path
from pcm_lib.planning import fast as fast_module
from pcm_lib.planning.problem import tree_path
from pcm_lib.visibility import Tracks, sightings
from pcm_lib.world import World

# The planners are compared in a field reaching 4.4 m; the default far bound (the arena's, 1 m),
# where bodies straddle or lie wholly beyond the far plane, is checked by
# test_planners_agree_when_a_body_straddles_or_lies_beyond_the_far_plane below.
PARAMS = ModelParams(far_units=100.0)
ROBOT, CUBE = cozmo_body(), cube_body()


def random_problem(rng, n_agents, dp, pred, half_width=0.6):
    names = tuple(f"agent{i + 1}" for i in range(n_agents)) + ("cube1", "cube2")
    scene = Scene(names, (ROBOT,) * n_agents + (CUBE, CUBE), n_agents, PARAMS)
    e = scene.n_entities
    while True:  # bodies apart, within half_width of the subject in x and y
        poses = np.column_stack([rng.uniform(-half_width, half_width, (e, 2)), rng.uniform(-np.pi, np.pi, e)])
        d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
        np.fill_diagonal(d, np.inf)
        if (d > scene.radii[:, None] + scene.radii[None, :]).all():
            break
    attributed = np.repeat(poses[None], n_agents, axis=0)
    attributed[1:, n_agents:, :2] += rng.normal(0, 0.1, (n_agents - 1, 2, 2))  # others believe otherwise
    prefs = rng.uniform(0, 1, (n_agents, e))
    im = normalise_rows(rng.uniform(0, 1, (n_agents, n_agents)) + np.eye(n_agents))
    return PlanningProblem(scene, 0, poses, attributed, prefs, im, dp, pred, bool(rng.integers(2)),
                           MoveSet.from_params(PARAMS))


def test_a_problem_after_another_is_the_one_its_constructor_builds_and_checks_the_shapes():
    rng = np.random.default_rng(7)
    last, new = random_problem(rng, 3, 2, True), random_problem(rng, 3, 2, True)
    attributed = new.attributed.copy()
    prob = PlanningProblem.after(last, new.poses.copy(), attributed, new.prefs.copy())
    plain = PlanningProblem(last.scene, last.subject, new.poses, new.attributed, new.prefs, last.im, last.dp,
                            last.pred, last.scb, last.moves)
    for name in ("poses", "attributed", "prefs", "im", "forward_m", "objects"):
        assert getattr(prob, name).tobytes() == getattr(plain, name).tobytes(), name
    assert prob.attributed is attributed and prob.forward_m is last.forward_m
    assert plan_fast(prob, np.random.default_rng(1)).path_fe.tobytes() == \
        plan_fast(plain, np.random.default_rng(1)).path_fe.tobytes()
    with pytest.raises(ValueError, match="prefs"):
        PlanningProblem.after(last, new.poses, attributed, new.prefs[:, :2])


CASES = [(a, dp, pred, seed) for a in (2, 3) for dp in (1, 2, 3) for pred in (False, True) for seed in range(6)
         if not (a == 3 and dp == 3 and seed > 1)]


@pytest.mark.parametrize("n_agents,dp,pred,seed", CASES)
def test_fast_planner_matches_reference(n_agents, dp, pred, seed):
    rng = np.random.default_rng(1000 * n_agents + 100 * dp + 10 * pred + seed)
    prob = random_problem(rng, n_agents, dp, pred)
    fast = plan_fast(prob, np.random.default_rng(seed))
    ref = plan_reference(prob, np.random.default_rng(seed))
    assert fast.path_fe.shape == (len(prob.moves) ** dp,)
    np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)
    assert fast.move == ref.move
    assert fast.fe == pytest.approx(ref.fe, abs=1e-9)


# many agents: packed (every pair can collide in imagination) and spread out (only some pairs can)
MANY = [(4, dp, pred, 0.45, seed) for dp in (1, 2, 3) for pred in (False, True) for seed in range(2)] + \
       [(4, 3, True, 1.2, seed) for seed in range(2)] + \
       [(8, 2, True, 0.5, 0), (8, 2, False, 0.5, 1), (8, 3, True, 0.55, 2), (8, 3, True, 1.5, 3)]


def test_planners_agree_when_a_body_straddles_or_lies_beyond_the_far_plane():
    """The comparison above with the default far bound (1 m).

    Once a case where they differed by 2e-6 in FE: cubes wholly beyond the far plane
    (v_p = 0) were clipped, leaving a +-1e-16 residue that differed between the
    planners' summation orders and that the quartic root of perceived value turned
    into 1e-4 of w.  Such bodies are now outside in both (tests/test_volume.py).
    """
    global PARAMS
    saved, PARAMS = PARAMS, ModelParams()
    try:
        test_fast_planner_matches_reference(2, 1, False, 2)
    finally:
        PARAMS = saved


@pytest.mark.parametrize("n_agents,dp,pred,half_width,seed", MANY)
def test_fast_planner_matches_reference_with_many_agents(n_agents, dp, pred, half_width, seed):
    rng = np.random.default_rng(7000 + 1000 * n_agents + 100 * dp + 10 * pred + seed)
    prob = random_problem(rng, n_agents, dp, pred, half_width)
    fast = plan_fast(prob, np.random.default_rng(seed))
    ref = plan_reference(prob, np.random.default_rng(seed))
    np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)
    assert fast.move == ref.move


def test_only_agents_that_can_meet_are_tested_and_blocking_still_happens():
    """The pruned collision test: in a spread-out crowd some pairs are skipped, the close ones kept.

    Two agents face each other 0.14 m apart (one imagined step each closes the gap);
    a third stands 1.5 m away.  The subject's predicted neighbour blocks its step,
    and planning agrees with the reference, which tests every pair.
    """
    names = ("agent1", "agent2", "agent3", "cube1", "cube2")
    scene = Scene(names, (ROBOT,) * 3 + (CUBE, CUBE), 3, PARAMS)
    poses = np.array([[0.0, 0.0, 0.0], [0.14, 0.0, np.pi], [0.0, 1.5, 0.0], [0.5, 0.3, 0.0], [-0.4, -0.5, 0.0]])
    prefs = np.full((3, 5), 0.5)
    prefs[:, 3] = 0.9  # everybody likes cube 1, ahead of the two neighbours
    prob = PlanningProblem(scene, 0, poses, np.repeat(poses[None], 3, axis=0), prefs, np.eye(3), 2, True, False,
                           MoveSet.from_params(PARAMS))
    poses_ = fast_module._Poses(prob, [0, 1, 2])
    assert poses_.near == [[1], [0], []]
    moved = poses_.moves(0, poses_.root[None])[0]
    forward = prob.moves.index("forward")
    assert moved[forward] == poses_.held[poses_.root[0], forward] != poses_.child[poses_.root[0], forward]
    fast, ref = plan_fast(prob, np.random.default_rng(0)), plan_reference(prob, np.random.default_rng(0))
    np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)


def test_fast_planner_matches_reference_on_mixed_bodies_and_move_sets():
    """The fast path's padded meshes, per-entity faces and pose table against the reference.

    A non-box body (different vertex and face counts), a move that turns and steps
    at once (its blocked result is a pose of its own), a backward step, and the
    imagination without collisions.
    """
    l_prism = Body.from_trimesh("L", trimesh.creation.extrude_polygon(
        Polygon([(0, 0), (0.09, 0), (0.09, 0.03), (0.03, 0.03), (0.03, 0.08), (0, 0.08)]), 0.05))
    ball = Body.from_trimesh("ball", trimesh.creation.icosphere(subdivisions=1, radius=0.025))
    variants = [
        (PARAMS, None),
        (ModelParams(far_units=100.0, allow_backward=True), None),
        (ModelParams(far_units=100.0, imagined_collisions=False), None),
        (PARAMS, MoveSet(("stay", "forward", "left", "right", "veer"), np.array([0.0, 0.06, 0.0, 0.0, 0.05]),
                         np.radians([0.0, 0.0, 40.0, -40.0, 20.0]))),
    ]
    variants += [(GROWING, None), (GROWING.model_copy(update={"allow_backward": True}), variants[-1][1])]
    for k, (params, moves) in enumerate(variants):
        for seed in range(3):
            rng = np.random.default_rng(50 + 10 * k + seed)
            base = random_problem(rng, 2, 2 + seed % 2, True)
            scene = Scene(base.scene.names, (ROBOT, ROBOT, l_prism, ball), 2, params)
            poses = base.poses.copy()
            poses[:2, :2] *= 0.5  # closer: collisions between agents happen in imagination
            attributed = np.repeat(poses[None], 2, axis=0)
            prob = PlanningProblem(scene, 0, poses, attributed, base.prefs, base.im, base.dp, True, base.scb,
                                   moves or MoveSet.from_params(params))
            fast = plan_fast(prob, np.random.default_rng(seed))
            ref = plan_reference(prob, np.random.default_rng(seed))
            np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)
            assert fast.move == ref.move


# imagination at the world's speed at the first step, one world step faster at each deeper one
GROWING = ModelParams(far_units=100.0, imagined_step_scale=1.0, imagined_step_growth=1.0)


def with_params(prob, params, **change):
    """The same decision in a scene with other parameters (and other fields of the problem changed)."""
    sc = prob.scene
    fields = dict(subject=prob.subject, poses=prob.poses, attributed=prob.attributed, prefs=prob.prefs, im=prob.im,
                  dp=prob.dp, pred=prob.pred, scb=prob.scb, moves=prob.moves) | change
    return PlanningProblem(Scene(sc.names, sc.bodies, sc.n_agents, params), **fields)


@pytest.mark.parametrize("n_agents,dp,pred,seed", [(a, dp, pred, seed) for a in (2, 3) for dp in (2, 3)
                                                   for pred in (False, True) for seed in range(3)
                                                   if not (a == 3 and dp == 3 and seed > 0)])
def test_fast_planner_matches_reference_when_the_imagined_step_grows_with_depth(n_agents, dp, pred, seed):
    """Growth on: the fast planner's per-level poses (no shared subtrees) against the node-by-node oracle."""
    rng = np.random.default_rng(3000 + 1000 * n_agents + 100 * dp + 10 * pred + seed)
    base = random_problem(rng, n_agents, dp, pred, half_width=0.35)  # close: imagined collisions happen
    for params in (GROWING, GROWING.model_copy(update={"imagined_step_scale": 2.0, "imagined_step_growth": 0.5})):
        prob = with_params(base, params)
        fast, ref = plan_fast(prob, np.random.default_rng(seed)), plan_reference(prob, np.random.default_rng(seed))
        np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)
        assert fast.move == ref.move


def test_imagined_poses_at_each_depth_are_where_the_growing_step_puts_them():
    """At depth k a forward step is step * (scale + growth (k - 1)); turns keep the world's angle.

    Two agents in open space, Pred on.  Along the subject's all-forward path (in
    both planners' trees and walked one state at a time), its position advances
    by 0.06, 0.12, 0.18 m (scale 1, growth 1); the other's predicted move at each
    depth moves it by 0 (a stay or a turn) or by that depth's step (here: a turn,
    then 0.12 and 0.18 m).
    """
    scene = Scene(("agent1", "agent2", "cube1", "cube2"), (ROBOT, ROBOT, CUBE, CUBE), 2, GROWING)
    poses = np.array([[0.0, 0.0, 0.3], [-0.6, 0.5, -0.5], [0.2, -0.8, 0.0], [-0.7, -0.6, 0.0]])
    prob = PlanningProblem(scene, 0, poses, np.repeat(poses[None], 2, axis=0), np.full((2, 4), 0.5) + [0, 0, 0.4, 0],
                           np.array([[0.9, 0.1], [0.1, 0.9]]), 3, True, False, MoveSet.from_params(GROWING))
    m, fwd, left = len(prob.moves), prob.moves.index("forward"), prob.moves.index("left")
    steps = 0.06 * np.array([1.0, 2.0, 3.0])
    heading = np.array([np.cos(0.3), np.sin(0.3)])
    ahead = steps.cumsum()[:, None] * heading
    leaf = fwd * (m * m + m + 1)
    walked = replay_path(prob, np.array([fwd] * 3))
    for plan in (plan_fast(prob, np.random.default_rng(0)), plan_reference(prob, np.random.default_rng(0))):
        path = tree_path(plan.tree, m, leaf)
        np.testing.assert_allclose(path.agents[:, 0, :2], ahead, rtol=0, atol=1e-12)
        np.testing.assert_allclose(path.agents, walked.agents, rtol=0, atol=1e-12)
        other = np.diff(np.concatenate([poses[None, 1, :2], path.agents[:, 1, :2]]), axis=0)
        moved = np.linalg.norm(other, axis=1)
        assert all(np.isclose(d, 0, atol=1e-12) or np.isclose(d, steps[k], atol=1e-12) for k, d in enumerate(moved))
        np.testing.assert_allclose(moved, [0.0, steps[1], steps[2]], rtol=0, atol=1e-12)  # it turns, then steps twice
        turned = tree_path(plan.tree, m, fwd * m * m + left * m + fwd)  # forward, left, forward
        np.testing.assert_allclose(turned.agents[1, 0], [*ahead[0], 0.3 + np.radians(40.0)], rtol=0, atol=1e-12)
        np.testing.assert_allclose(turned.agents[2, 0, :2], ahead[0] + steps[2] * np.array(
            [np.cos(0.3 + np.radians(40.0)), np.sin(0.3 + np.radians(40.0))]), rtol=0, atol=1e-12)


def test_a_longer_deeper_step_is_still_blocked_in_imagination_and_the_plan_goes_round_it():
    """A liked cube 0.25 m ahead: the first step (0.06 m) is free, the second (0.12 m, to 0.18 m) would enter it.

    The subject keeps its position at depth 2 (Algorithm 3's blocked move), where
    the same step without growth (to 0.12 m) is free, and without imagined
    collisions it goes through to 0.18 m.  The collision changes the plan: with
    it, the least FE is to stay now and take the longer depth-2 step from here
    (to 0.12 m, free); without growth or without collisions, forward twice.  Both
    planners agree on every path and on the move.
    """
    scene = Scene(("agent", "cube"), (ROBOT, CUBE), 1, GROWING)
    poses = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0]])
    prob = PlanningProblem(scene, 0, poses, poses[None], np.array([[0.5, 0.9]]), np.eye(1), 2, False, False,
                           MoveSet.from_params(GROWING))
    m, fwd, stay = len(prob.moves), prob.moves.index("forward"), prob.moves.index("stay")
    for params, x, best in (
            (GROWING, [0.06, 0.06], (stay, fwd)),
            (GROWING.model_copy(update={"imagined_step_growth": 0.0}), [0.06, 0.12], (fwd, fwd)),
            (GROWING.model_copy(update={"imagined_collisions": False}), [0.06, 0.18], (fwd, fwd))):
        p = with_params(prob, params)
        fast, ref = plan_fast(p, np.random.default_rng(0)), plan_reference(p, np.random.default_rng(0))
        np.testing.assert_allclose(fast.path_fe, ref.path_fe, rtol=0, atol=1e-9)
        for plan in (fast, ref):
            np.testing.assert_allclose(tree_path(plan.tree, m, fwd * m + fwd).agents[:, 0, 0], x, rtol=0, atol=1e-12)
            assert divmod(int(np.argmin(plan.path_fe)), m) == best and plan.move == best[0]
        if best[0] == stay:  # stay, then the depth-2 step: free, as far as that step goes
            np.testing.assert_allclose(tree_path(fast.tree, m, stay * m + fwd).agents[:, 0, 0], [0.0, 0.12],
                                       rtol=0, atol=1e-12)


def test_prediction_changes_the_plan_somewhere():
    """Pred is not inert: on some scenes predicting the other changes the path costs."""
    rng = np.random.default_rng(7)
    changed = 0
    for _ in range(5):
        prob = random_problem(rng, 2, 2, True)
        off = PlanningProblem(prob.scene, 0, prob.poses, prob.attributed, prob.prefs, prob.im, 2, False,
                              prob.scb, prob.moves)
        changed += not np.allclose(plan_fast(prob, rng).path_fe, plan_fast(off, rng).path_fe)
    assert changed > 0


def run_alone(pref, dp=1, ticks=25):
    scene = Scene(("agent", "cube"), (ROBOT, CUBE), 1, PARAMS)
    init = np.array([[0.0, 0.0, 0.2], [0.3, 0.05, 0.0]])
    mind = Mind(scene, 0, AgentSpec("agent", np.array([[0.5, pref]]), np.eye(1), np.eye(1), dp), init, seed=0)
    world, tracks, dist = World(scene, init), Tracks.new(2), []
    for t in range(ticks):
        sights = sightings(scene, world.poses, 0, tracks, (None, None))
        world.apply_move(0, mind.step(t, world.poses[0], sights, {}).move)
        dist.append(float(aa_move(world.poses[0], world.poses[1])))
    return world.poses, np.array(dist)


def test_liked_cube_is_approached_at_dp1():
    poses, dist = run_alone(0.9)
    assert dist[-1] < 0.15 < 0.30  # from 0.30 m to within reach
    assert bool(in_field(poses[0], poses[1:, :2], PARAMS)[0])


def test_disliked_cube_is_fled_at_dp1():
    """Fled: the agent turns its back on it (Situation 1's 'reflex-like avoidance') and stays far.

    A far, mildly disliked cube (mu just under q_n) still pulls a little through uncertainty
    reduction, so the agent may take a step before turning away (docs/model.md); it never
    comes near the distance at which it settles by a liked cube.
    """
    poses, dist = run_alone(0.1)
    liked_poses, liked = run_alone(0.9)
    assert not bool(in_field(poses[0], poses[1:, :2], PARAMS)[0])  # turned out of view
    assert dist.min() > liked[-1] + 0.1


def test_a_reused_plan_draws_its_tie_as_choose_first_move_does():
    """Mind._decide's draw among a kept plan's tied first moves: rng.choice's value and generator state."""
    for seed in range(200):
        choice, direct = np.random.default_rng(seed), np.random.default_rng(seed)
        for n in range(2, 28):
            firsts = np.arange(n) * 3 + seed % 3
            assert int(choice.choice(firsts)) == int(firsts[direct.integers(0, len(firsts))])
            assert choice.bit_generator.state == direct.bit_generator.state


def test_ties_are_broken_by_the_seed():
    """Two planners, two seeds: the choice among equal paths follows the generator only."""
    scene = Scene(("agent", "cube"), (ROBOT, CUBE), 1, PARAMS)
    far = np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # cube behind: every path costs the same
    prob = PlanningProblem(scene, 0, far, far[None], np.array([[0.5, 0.9]]), np.eye(1), 2, False, False,
                           MoveSet.from_params(PARAMS))
    moves = {plan_fast(prob, np.random.default_rng(s)).move for s in range(20)}
    assert len(moves) > 1
    assert [plan_fast(prob, np.random.default_rng(s)).move for s in range(5)] == \
        [plan_reference(prob, np.random.default_rng(s)).move for s in range(5)]
