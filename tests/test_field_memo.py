"""perspective.FieldMemo against the plain view_fields: the same bits, batch by batch, on real runs."""

import numpy as np
import pytest

from pcm_lib import perspective
from pcm_lib.bodies import cozmo_body, cube_body
from pcm_lib.params import ModelParams
from pcm_lib.perspective import FieldMemo, Scene, view_fields, view_sigma
from pcm_lib.scenario import build, draw_layout, load_scenario
from pcm_lib.simulation import run
from pcm_lib.volume import face_sums, inside_face_determinants


def _same(view, plain) -> None:
    for name in ("viewers", "v_p", "gamma", "sigma"):
        got, want = getattr(view, name), getattr(plain, name)
        assert got.shape == want.shape and got.tobytes() == want.tobytes(), name


def _scene() -> Scene:
    bot, cube = cozmo_body(), cube_body()
    return Scene(("a", "b", "c1", "c2"), (bot, bot, cube, cube), 2, ModelParams())


def test_a_batch_sums_a_bodys_inside_faces_face_after_face_and_a_lone_placement_pairwise():
    """The reason the memo keeps v_p both ways: view_fields' rows depend on their batch in the last bits."""
    sc = _scene()
    # one cube wholly in a's field, the other behind it: each row has one inside cube placement, the batch two
    rows, worlds = np.array([0, 0]), None
    for k in range(50):
        world = np.array([[0.0, 0.0, 0.0], [-0.5, 0.3, 0.0], [0.25 + 0.003 * k, 0.04, 0.3], [-0.4, -0.3, 1.0]])
        viewer_poses = np.array([world[0], world[0] + [0.0, 0.001, 0.0]])
        batch = view_fields(sc, rows, viewer_poses, np.stack([world, world]))
        alone = [view_fields(sc, rows[:1], viewer_poses[i : i + 1], world[None]) for i in range(2)]
        if any(batch.v_p[i, 2] != alone[i].v_p[0, 2] for i in range(2)):
            worlds = np.stack([world, world])
            break
    assert worlds is not None and (batch.v_p[:, 2] > 0).all() and (batch.v_p[:, 3] == 0).all()
    verts = perspective._placed_meshes(sc.bodies[2].vertices, viewer_poses, worlds[:, 2], sc.params)[0]
    among, lone = face_sums(inside_face_determinants(verts, sc.bodies[2].faces, sc.params))
    assert among.tobytes() == batch.v_p[:, 2].tobytes()
    assert lone.tobytes() == np.array([alone[0].v_p[0, 2], alone[1].v_p[0, 2]]).tobytes()
    memo = FieldMemo(sc)
    _same(memo(sc, rows, viewer_poses, worlds), batch)
    for i in range(2):  # every placement kept from the batch, rebuilt as a lone row
        _same(memo(sc, rows[i : i + 1], viewer_poses[i : i + 1], worlds[i : i + 1]), alone[i])


def test_the_memo_serves_one_scene_and_forgets_beyond_its_bounds():
    sc = _scene()
    memo = FieldMemo(sc, size=2, placements=5)
    rng = np.random.default_rng(3)
    for _ in range(6):
        world = np.concatenate([rng.uniform(-0.4, 0.4, (4, 2)), rng.uniform(-3, 3, (4, 1))], axis=1)
        _same(memo(sc, np.array([1]), world[None, 1], world[None]), view_fields(sc, np.array([1]), world[None, 1],
                                                                                world[None]))
        assert len(memo._placed) <= 5 and len(memo._kept) <= 2
    with pytest.raises(ValueError, match="one scene"):
        memo(_scene(), np.array([0]), world[None, 0], world[None])


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation4", "fb"), ("crowd", None)])
def test_every_batch_of_a_run_equals_view_fields(monkeypatch, situation, condition):
    """Every batch the minds ask their memos for during a run, against view_fields and view_sigma."""
    sc = load_scenario(situation)
    setup = build(sc, condition or next(iter(sc.conditions)))
    asked = []
    call, sigma = FieldMemo.__call__, FieldMemo.sigma

    def fields(self, scene, viewers, viewer_poses, entity_poses):
        out = call(self, scene, viewers, viewer_poses, entity_poses)
        asked.append(("fields", np.array(viewers), np.array(viewer_poses), np.array(entity_poses), out))
        return out

    def sigmas(self, viewer_poses, entity_poses):
        out = sigma(self, viewer_poses, entity_poses)
        asked.append(("sigma", None, np.array(viewer_poses), np.array(entity_poses), out))
        return out

    monkeypatch.setattr(FieldMemo, "__call__", fields)
    monkeypatch.setattr(FieldMemo, "sigma", sigmas)
    run(setup, draw_layout(sc, setup.scene, np.random.default_rng(5)), 5)
    assert sum(kind == "fields" for kind, *_ in asked) > 10
    for kind, viewers, viewer_poses, entity_poses, out in asked:
        if kind == "fields":
            _same(out, view_fields(setup.scene, viewers, viewer_poses, entity_poses))
        else:
            assert out.tobytes() == view_sigma(setup.scene, viewer_poses, entity_poses).tobytes()


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation4", "fb")])
def test_a_mind_that_reuses_decides_as_one_that_recomputes_every_tick(situation, condition):
    """Mind's reuses (problem, inference, appraisal, plan, fields, the beliefs' field tests) against a twin that
    forgets them before each step."""
    from pcm_lib.simulation import make_minds
    from pcm_lib.visibility import Tracks, sightings
    from pcm_lib.world import World

    sc = load_scenario(situation)
    setup = build(sc, condition)
    initial = draw_layout(sc, setup.scene, np.random.default_rng(2))
    minds, twins = make_minds(setup, initial, 2), make_minds(setup, initial, 2)
    world = World(setup.scene, initial, setup.events, setup.iterations)
    tracks = [Tracks.new(setup.scene.n_entities) for _ in minds]
    valence = {i: 0.0 for i in range(len(minds))}
    now, reused = world.reset(), 0
    while not now.over:
        decisions = []
        for i, (mind, twin) in enumerate(zip(minds, twins)):
            seen = sightings(setup.scene, now.poses, i, tracks[i], setup.kinds)
            heard = {j: v for j, v in valence.items() if j != i}
            before = (mind._problem, mind._last_appraisal)
            twin._problem = twin._last_inference = twin._last_sigma = twin._last_plan = twin._last_appraisal = None
            twin._fields = FieldMemo(setup.scene)
            twin.beliefs._witnessed.clear()
            d = mind.step(now.tick, now.poses[i], seen, heard, hold=i in now.held)
            e = twin.step(now.tick, now.poses[i], seen, heard, hold=i in now.held)
            # the problem given again, or the fields of the last appraisal with new preferences
            reused += mind._problem is before[0] or (before[1] is not None and mind._last_appraisal is not before[1]
                                                     and mind._last_appraisal[0] == before[1][0])
            for name in ("move", "valence", "e_pos", "e_neg", "fe", "plan_fe", "mu", "sigma", "prefs"):
                assert np.asarray(getattr(d, name)).tobytes() == np.asarray(getattr(e, name)).tobytes(), (now.tick, name)
            mine, plain = mind._problem[1], twin._problem[1]  # PlanningProblem.after against the constructor
            for name in ("poses", "attributed", "prefs", "im", "forward_m", "objects"):
                got, want = getattr(mine, name), getattr(plain, name)
                assert got.shape == want.shape and got.tobytes() == want.tobytes(), (now.tick, name)
            assert (mine.subject, mine.dp, mine.pred, mine.scb) == (plain.subject, plain.dp, plain.pred, plain.scb)
            assert mind.certainty.tobytes() == twin.certainty.tobytes()
            assert mind.certainty_tick.tobytes() == twin.certainty_tick.tobytes()
            assert mind.rng.bit_generator.state == twin.rng.bit_generator.state
            decisions.append(d)
        step = world.step({a: d.move for a, d in zip(world.agents, decisions)})
        valence = {i: d.valence for i, d in enumerate(decisions)}
        now = step.next
    assert reused > 0


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation4", "fb")])
def test_the_placed_meshes_of_a_run_are_world_to_local_of_the_placed_vertices(monkeypatch, situation, condition):
    """_local_vertices, the placing that view_fields and the memo share, against the plain composition."""
    from pcm_lib.geometry import body_vertices_world, world_to_local

    sc = load_scenario(situation)
    setup = build(sc, condition)
    asked = []
    local = perspective._local_vertices

    def placed(vertices, viewer_poses, entity_poses, p):
        out = local(vertices, viewer_poses, entity_poses, p)
        asked.append((np.array(vertices), np.array(viewer_poses), np.array(entity_poses), p, out.copy()))
        return out

    monkeypatch.setattr(perspective, "_local_vertices", placed)
    run(setup, draw_layout(sc, setup.scene, np.random.default_rng(5)), 5)
    assert len(asked) > 10
    for vertices, viewer_poses, entity_poses, p, out in asked:
        plain = world_to_local(body_vertices_world(vertices, entity_poses), viewer_poses[:, None, :], p)
        assert out.shape == plain.shape and out.tobytes() == plain.tobytes()


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation3", None), ("situation4", "fb"),
                                                  ("crowd", None)])
def test_the_appraisal_of_a_run_is_subject_cost_and_view_fields_of_the_present_state(situation, condition):
    """Each decision's C_s, mu and sigma against subject_cost and the own field by view_fields, the plain path."""
    from pcm_lib.perspective import field_values
    from pcm_lib.planning.problem import subject_cost
    from pcm_lib.simulation import make_minds

    sc = load_scenario(situation)
    setup = build(sc, condition or next(iter(sc.conditions)))
    initial = draw_layout(sc, setup.scene, np.random.default_rng(7))
    minds, checked = make_minds(setup, initial, 7), []

    def check(rec):
        for mind, d in zip(minds, rec.decisions):
            prob, s = mind.problem(), mind.subject
            own = prob.poses
            assert d.fe == float(subject_cost(prob, own[None, : setup.scene.n_agents])[0])
            view = view_fields(setup.scene, np.array([s]), own[None, s], own[None])
            mu = field_values(setup.scene, view, prob.prefs[s])[0]
            mu[s] = setup.scene.params.q_n
            assert d.mu.tobytes() == mu.tobytes() and d.sigma.tobytes() == view.sigma[0].tobytes()
            checked.append(d.fe)

    run(setup, initial, 7, on_tick=check, minds=minds)
    assert len(checked) > 50 and len(set(checked)) > 3


@pytest.mark.parametrize("situation, condition", [("situation1", "dp3"), ("situation3", "sad"), ("situation4", "fb"),
                                                  ("crowd", None)])
def test_the_appraisals_free_energy_in_floats_is_values_free_energy_on_a_run(monkeypatch, situation, condition):
    """Every free energy the minds' appraisals sum in floats during a run, against values_free_energy, bit for bit."""
    from pcm_lib import mind as mind_module

    sc = load_scenario(situation)
    setup = build(sc, condition or next(iter(sc.conditions)))
    floats, asked = perspective.values_free_energy_floats, []

    def recorded(scene, view, mu):
        out = floats(scene, view, mu)
        asked.append((view, np.array(mu), out))
        return out

    monkeypatch.setattr(perspective, "values_free_energy_floats", recorded)
    monkeypatch.setattr(mind_module, "values_free_energy_floats", recorded)
    run(setup, draw_layout(sc, setup.scene, np.random.default_rng(4)), 4)
    assert len(asked) > 10
    for view, mu, out in asked:
        assert out.tobytes() == perspective.values_free_energy(setup.scene, view, mu).tobytes()


def test_free_energy_in_floats_is_values_free_energy_on_random_fields():
    """Random fields of 2 to 9 entities (9 and more go to values_free_energy), values and uncertainties at the edges too."""
    from pcm_lib.appraisal import view_kl, view_kl_floats

    rng = np.random.default_rng(8)
    bot, cube = cozmo_body(), cube_body()
    for e in range(2, 10):
        sc = Scene(tuple(f"x{i}" for i in range(e)), (bot,) * e, 1, ModelParams())
        for n in (1, 2, 3, 7):
            for _ in range(30):
                mu = rng.choice([rng.random((n, e)), np.full((n, e), sc.params.q_n), rng.random((n, e)).round(1)])
                sigma = rng.random((n, e)) ** rng.choice([1, 4, 12])
                view = perspective.FieldView(rng.integers(0, e, n), np.zeros((n, e)), np.zeros((n, e)), sigma)
                got = perspective.values_free_energy_floats(sc, view, mu)
                assert got.tobytes() == perspective.values_free_energy(sc, view, mu).tobytes()
                p = sc.params
                assert np.array(view_kl_floats(mu.ravel().tolist(), sigma.ravel().tolist(), p.mu0, p.sigma0,
                                               p.variance_floor, sc.kl_const)).tobytes() == view_kl(
                    mu, sigma, p.mu0, p.sigma0, p.variance_floor, sc.kl_const).ravel().tobytes()
