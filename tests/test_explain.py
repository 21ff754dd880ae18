"""Seeing inside a mind: the planners' imagined paths, the recorded pcm.Mind messages, `pcm explain`.

The pure part: both planners expose the same tree, its best path replays
through the model step by step, and the cost's terms sum to the cost the
planner uses.  The recorded part: one real run of situation 4 'fb' (every
service its own process over Zenoh on loopback), read back with the standard
MCAP reader, replayed through the model, and explained.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from pcm_lib import topics
from pcm_lib.bodies import cozmo_body, cube_body
from pcm_lib.influence import normalise_rows
from pcm_lib.messages import MindMsg, WorldState
from pcm_lib.moves import MoveSet
from pcm_lib.params import ModelParams
from pcm_lib.perspective import Scene
from pcm_lib.planning import PlanningProblem, cost_terms, plan_fast, plan_reference, replay_path, subject_cost
from pcm_lib.scenario import build, load_scenario
from services.runtime.recorder import McapLog

ROOT = Path(__file__).parent.parent
PARAMS = ModelParams(far_units=100.0)


def pcm(*args):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)


def random_problem(rng, n_agents, dp, pred, scb):
    names = tuple(f"agent{i + 1}" for i in range(n_agents)) + ("cube1", "cube2")
    scene = Scene(names, (cozmo_body(),) * n_agents + (cube_body(),) * 2, n_agents, PARAMS)
    e = scene.n_entities
    while True:  # bodies apart, within 0.5 m of the origin in x and y
        poses = np.column_stack([rng.uniform(-0.5, 0.5, (e, 2)), rng.uniform(-np.pi, np.pi, e)])
        d = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
        np.fill_diagonal(d, np.inf)
        if (d > scene.radii[:, None] + scene.radii[None, :]).all():
            break
    attributed = np.repeat(poses[None], n_agents, axis=0)
    attributed[1:, n_agents:, :2] += rng.normal(0, 0.1, (n_agents - 1, 2, 2))  # the others believe otherwise
    prefs = rng.uniform(0, 1, (n_agents, e))
    im = normalise_rows(rng.uniform(0, 1, (n_agents, n_agents)) + np.eye(n_agents))
    return PlanningProblem(scene, 0, poses, attributed, prefs, im, dp, pred, scb, MoveSet.from_params(PARAMS))


PURE = [(a, dp, pred, scb, seed) for a in (2, 3) for dp in (1, 2, 3) for pred in (False, True) for scb in (False, True)
        for seed in range(2) if not (a == 3 and dp == 3 and seed)]


@pytest.mark.parametrize("n_agents,dp,pred,scb,seed", PURE)
def test_both_planners_imagine_the_same_best_path_and_it_replays_through_the_model(n_agents, dp, pred, scb, seed):
    prob = random_problem(np.random.default_rng(100 * n_agents + 10 * dp + 5 * pred + 2 * scb + seed), n_agents, dp,
                          pred, scb)
    fast = plan_fast(prob, np.random.default_rng(seed))
    ref = plan_reference(prob, np.random.default_rng(seed))
    assert fast.move == ref.move
    a, b = fast.best_path(), ref.best_path()
    assert a.leaf == b.leaf and a.leaf // len(prob.moves) ** (dp - 1) == fast.move
    np.testing.assert_array_equal(a.moves, b.moves)
    np.testing.assert_array_equal(a.predicted, b.predicted)
    np.testing.assert_allclose(a.agents, b.agents, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.costs, b.costs, rtol=0, atol=1e-9)
    assert a.fe == fast.path_fe[a.leaf] == fast.fe
    # the tree's path, walked again one state at a time, is the same path with the same FE
    again = replay_path(prob, a.moves)
    assert again.leaf == a.leaf
    np.testing.assert_array_equal(again.predicted, a.predicted)
    np.testing.assert_allclose(again.agents, a.agents, rtol=0, atol=1e-12)
    np.testing.assert_allclose(again.costs, a.costs, rtol=0, atol=1e-9)
    assert again.fe == pytest.approx(fast.fe, abs=1e-9)
    if pred:  # somebody is predicted at every step, nobody predicts the subject
        assert (a.predicted[:, 1:] >= 0).all() and (a.predicted[:, 0] == -1).all()
    else:
        assert (a.predicted == -1).all()
    # every other path of the tree replays too (the fast planner's tree is the reference's, leaf by leaf)
    for leaf in np.random.default_rng(seed).choice(len(fast.path_fe), size=3, replace=False):
        moves = np.array(np.unravel_index(leaf, (len(prob.moves),) * dp))
        assert replay_path(prob, moves).fe == pytest.approx(fast.path_fe[leaf], abs=1e-9)


@pytest.mark.parametrize("scb", [False, True])
def test_the_cost_terms_sum_to_the_cost_the_planner_uses(scb):
    rng = np.random.default_rng(7)
    prob = random_problem(rng, 3, 1, True, scb)
    states = np.stack([random_problem(rng, 3, 1, True, scb).poses[:3] for _ in range(12)])
    terms = cost_terms(prob, states)
    assert terms.shape == (12, 3, prob.scene.n_entities)
    np.testing.assert_allclose(terms.sum(axis=(1, 2)), subject_cost(prob, states), rtol=1e-12, atol=0)
    assert (terms[:, [0, 1, 2], [0, 1, 2]] == 0).all()  # no perspective weighs itself
    assert (terms > 0).sum() > 12 * 3  # several perspectives and entities weigh in each state
    # a perspective the subject does not weigh has no terms
    im = prob.im.copy()
    im[0] = [1.0, 0.0, 0.0]
    alone = PlanningProblem(prob.scene, 0, prob.poses, prob.attributed, prob.prefs, im, 1, True, scb, prob.moves)
    t = cost_terms(alone, states)
    assert (t[:, 1:] == 0).all() and (t[:, 0].sum(axis=1) > 0).all()
    np.testing.assert_allclose(t.sum(axis=(1, 2)), subject_cost(alone, states), rtol=1e-12, atol=0)


# --- one real run of situation 4 'fb' -------------------------------------------------------------

SEED = 3


@pytest.fixture(scope="module")
def fb_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fb") / "run"
    r = pcm("run", "situation4", "--condition", "fb", "--seed", str(SEED), "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    path = out / "run.mcap"
    minds, states, moves = {}, {}, {}
    with open(path, "rb") as f:  # the standard reader, as any MCAP tool reads it
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages():
            if schema is not None and schema.name == MindMsg.SCHEMA:
                m = MindMsg.decode(msg.data)
                assert channel.topic == topics.mind(m.run_id, m.agent)
                assert json.loads(schema.data)["title"] == "MindMsg"
                minds[(m.agent, m.tick)] = m
            elif schema is not None and schema.name == WorldState.SCHEMA:
                w = WorldState.decode(msg.data)
                if not w.done:
                    states[w.tick] = w
            elif schema is not None and schema.name == "pcm.Move":
                d = json.loads(msg.data)
                moves[(d["agent"], d["tick"])] = d["move"]
    return path, minds, states, moves


def test_every_agent_records_its_mind_at_every_tick(fb_run):
    path, minds, _, moves = fb_run
    setup = build(load_scenario("situation4"), "fb")
    for agent in ("agent1", "agent2"):
        assert sorted(t for a, t in minds if a == agent) == list(range(setup.iterations))
    for (agent, t), m in minds.items():
        assert m.chosen == moves[(agent, t)]
        assert m.planned == (t >= 3 and t not in (28, 29))  # held: the first three ticks, and before the swap
        if m.planned:
            assert len(m.path) == m.dp and m.fe == m.first_move_fe[m.moves.index(m.chosen)]
            assert m.margin == pytest.approx(min(f for i, f in enumerate(m.first_move_fe)
                                                 if m.moves[i] != m.chosen) - m.fe, abs=0)
            assert sum(s.fe for s in m.path) == pytest.approx(m.fe, abs=1e-12)
            assert sum(sum(map(sum, s.terms)) for s in m.path) == pytest.approx(m.fe, abs=1e-9)
            rival = m.rival  # the best path under the next best first move
            assert rival.moves[0] != m.chosen and len(rival.moves) == m.dp
            assert rival.fe == m.first_move_fe[m.moves.index(rival.moves[0])]
            assert rival.fe == pytest.approx(m.fe + m.margin, abs=1e-12)
            assert sum(map(sum, rival.terms)) == pytest.approx(rival.fe, abs=1e-9)
        else:
            assert m.rival is None and not m.path and m.margin is None
    assert any(m.path and m.path[0].predicted for (a, _), m in minds.items() if a == "agent1")  # agent1 has Pred


def test_the_recorded_best_path_replayed_through_the_model_gives_the_recorded_fe(fb_run):
    _, minds, _, _ = fb_run
    setup = build(load_scenario("situation4"), "fb")
    sc = setup.scene
    moves = MoveSet.from_params(sc.params)
    names = list(sc.names)
    replayed = blocked = 0
    for (agent, t), m in sorted(minds.items()):
        if not m.planned:
            continue
        s = names.index(agent)
        spec = setup.specs[s]
        own = np.array([m.own[n] for n in names])
        attributed = np.repeat(own[None], sc.n_agents, axis=0)
        for other, world in m.attributed.items():
            attributed[names.index(other), sc.n_agents:] = [world[n] for n in names[sc.n_agents:]]
        prob = PlanningProblem(sc, s, own, attributed, np.array(m.prefs), spec.im, spec.dp, spec.pred, spec.scb, moves)
        path = replay_path(prob, np.array([moves.index(step.move) for step in m.path]))
        assert path.fe == pytest.approx(m.fe, abs=1e-9), (agent, t)
        rival = replay_path(prob, np.array([moves.index(x) for x in m.rival.moves]))
        assert rival.fe == pytest.approx(m.rival.fe, abs=1e-9), (agent, t)
        walked = np.concatenate([own[None, s], rival.agents[:, s]])  # the replay's own poses, start first
        assert m.rival.blocked == [x != "stay" and bool(np.allclose(walked[k + 1], walked[k], atol=1e-12))
                                   for k, x in enumerate(m.rival.moves)], (agent, t)
        blocked += any(m.rival.blocked)
        for k, step in enumerate(m.path):
            assert step.cost == pytest.approx(path.costs[k], abs=1e-9)
            np.testing.assert_allclose([step.poses[n] for n in names[: sc.n_agents]], path.agents[k], atol=1e-12)
            assert step.predicted == {names[o]: moves.names[path.predicted[k, o]]
                                      for o in range(sc.n_agents) if path.predicted[k, o] >= 0}
        replayed += 1
    assert replayed == 2 * (setup.iterations - 5)
    assert blocked > 0  # the runner-up path meets a body in imagination at some tick of this run


def test_in_false_belief_the_attributed_world_keeps_the_cubes_old_places(fb_run):
    _, minds, states, _ = fb_run
    before = states[29].poses  # the last tick before the swap
    after = states[30].poses
    cubes = ("cube1", "cube2")
    assert np.allclose(after["cube1"][:2], before["cube2"][:2]) and np.allclose(after["cube2"][:2], before["cube1"][:2])
    for t in range(31, 70):
        m = minds[("agent1", t)]
        for c in cubes:  # agent1 saw the swap; it knows agent2, turned away, did not
            assert np.allclose(m.own[c][:2], after[c][:2], atol=1e-9), (t, c)
            assert np.allclose(m.attributed["agent2"][c][:2], before[c][:2], atol=1e-9), (t, c)
    for t in range(3, 28):  # before the swap both worlds are the truth
        m = minds[("agent1", t)]
        for c in cubes:
            assert np.allclose(m.attributed["agent2"][c][:2], m.own[c][:2], atol=1e-9)


def test_pcm_explain_prints_terms_that_add_up_to_the_paths_fe(fb_run):
    path, minds, _, _ = fb_run
    m = minds[("agent1", 35)]
    r = pcm("explain", str(path), "--agent", "agent1", "--tick", "35")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"agent1 at tick 35: moves {m.chosen}"
    first = dict(re.findall(r"^  (\w+) +(\d+\.\d{6})(?:  <- chosen)?$", r.stdout, re.M))
    assert {k: float(v) for k, v in first.items()} == pytest.approx(dict(zip(m.moves, m.first_move_fe)), abs=5e-7)
    assert re.search(rf"^  {m.chosen} +\d+\.\d+  <- chosen$", r.stdout, re.M)
    terms = re.findall(r"^  ((?:your own|agent\d's) perspective of \w+): +([+-]\d+\.\d{6})$", r.stdout, re.M)
    assert {label for label, _ in terms} >= {"agent2's perspective of you", "your own perspective of cube1"}
    fe = float(re.search(r"the chosen path's FE (\d+\.\d+)", r.stdout).group(1))
    assert fe == pytest.approx(m.fe, abs=5e-7)
    assert sum(float(v) for _, v in terms) == pytest.approx(fe, abs=5e-7 * (len(terms) + 1))
    total = float(re.search(r"sum of the terms: +([+-]\d+\.\d+)", r.stdout).group(1))
    assert total == pytest.approx(fe, abs=1e-6)
    against = float(re.search(r"sum \(minus the margin\): +([+-]\d+\.\d+)", r.stdout).group(1))
    assert against == pytest.approx(-m.margin, abs=1e-8)  # what the choice won on adds up to its margin
    assert "agent2 believes cube1 at" in r.stdout  # the false belief, beside the subject's own


def test_pcm_explain_refuses_bad_input_in_one_line(fb_run, tmp_path):
    path, _, _, _ = fb_run
    other = tmp_path / "states.mcap"  # a recording of world states only
    log = McapLog(other)
    log.write(topics.world_state("r"), WorldState.make(run_id="r", tick=0, sender="world", poses={}).encode())
    log.close()
    (tmp_path / "notes.txt").write_text("not a recording\n")
    for args, words in [
        ((str(path), "--agent", "agent9", "--tick", "35"), "no agent 'agent9'"),
        ((str(path), "--agent", "agent1", "--tick", "700"), "no mind message at tick 700"),
        ((str(tmp_path / "notes.txt"), "--agent", "agent1", "--tick", "1"), "not a recording"),
        ((str(tmp_path / "none.mcap"), "--agent", "agent1", "--tick", "1"), "no such file"),
        ((str(other), "--agent", "agent1", "--tick", "0"), "no pcm.Mind messages"),
    ]:
        r = pcm("explain", *args)
        assert r.returncode == 2 and r.stdout == "", args
        assert len(r.stderr.strip().splitlines()) == 1 and words in r.stderr, (args, r.stderr)
