"""The PettingZoo environment: PettingZoo's own tests, and the same run as simulation.run."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from pcm_lib.env import MindPolicy, parallel_env, to_own_frame, to_world_frame
from pcm_lib.scenario import build, draw_layout, load_scenario
from pcm_lib.simulation import run as run_direct
from pcm_lib.trajectory import layout_rng

DOC = Path(__file__).resolve().parents[1] / "docs" / "env.md"


def direct(scenario: str, condition: str, seed: int):
    sc = load_scenario(scenario)
    setup = build(sc, condition)
    return run_direct(setup, draw_layout(sc, setup.scene, layout_rng(seed)), seed)


def assert_same_run(records, expected) -> None:
    assert len(records) == len(expected)
    for r, e in zip(records, expected):
        assert r.tick == e.tick and r.events == e.events and r.blocked == e.blocked
        np.testing.assert_allclose(r.poses, e.poses, rtol=0, atol=1e-12)
        for d, de in zip(r.decisions, e.decisions):
            assert d.move_name == de.move_name, f"tick {r.tick}"
            assert d.fe == pytest.approx(de.fe, abs=1e-9) and d.valence == pytest.approx(de.valence, abs=1e-9)


def play(env, policies=None):
    """Run the environment to its end; each exposed agent's action from its policy."""
    obs, infos = env.reset()
    policies = {a: make(env, a) for a, make in (policies or {}).items()}
    rewards_seen = []
    while env.tick < env.setup.iterations:
        obs, rewards, term, trunc, infos = env.step({a: policies[a](obs[a]) for a in env.agents})
        rewards_seen.append(rewards)
    return rewards_seen


@pytest.mark.parametrize("scenario,condition,seed", [("situation1", "dp3", 0), ("situation4", "fb", 2)])
def test_every_agent_by_its_pcm_mind_is_simulation_run(scenario, condition, seed):
    """Exposed agents played by PCM minds from their observations alone; or kept inside as PCM minds."""
    expected = direct(scenario, condition, seed)
    env = parallel_env(scenario, condition=condition, seed=seed)
    assert env.possible_agents == ["agent1", "agent2"]
    rewards = play(env, {"agent1": MindPolicy, "agent2": MindPolicy})
    assert_same_run(env.records, expected)
    # the reward is minus the FE of the agent's own field in the state its move led to
    for t in range(len(expected) - 1):
        assert rewards[t]["agent1"] == pytest.approx(-expected[t + 1].decisions[0].fe, abs=1e-9)
    inside = parallel_env(scenario, condition=condition, seed=seed, pcm_agents=["agent1", "agent2"])
    assert inside.possible_agents == []
    play(inside)
    assert_same_run(inside.records, expected)


def test_one_agent_exposed_beside_a_pcm_agent():
    expected = direct("situation3", "sad", 1)
    env = parallel_env("situation3", condition="sad", seed=1, pcm_agents=["agent2"])
    assert env.possible_agents == ["agent1"]
    play(env, {"agent1": MindPolicy})
    assert_same_run(env.records, expected)
    assert env.trajectory().to_pandas().shape[0] == 2 * 70


def test_another_policy_changes_the_run_but_not_the_rules():
    env = parallel_env("situation1", condition="dp1", seed=0, pcm_agents=["agent2"])
    obs, infos = env.reset()
    assert env.observation_space("agent1").contains(obs["agent1"])
    assert infos["agent1"]["held"] and obs["agent1"]["hold"] == 1  # the first iterations hold everyone
    forward = env.moves.index("forward")
    for _ in range(env.setup.iterations):
        obs, rewards, term, trunc, infos = env.step({"agent1": forward})
        if env.agents:
            assert env.observation_space("agent1").contains(obs["agent1"])
    assert trunc == {"agent1": True} and env.agents == []
    moves = [r.decisions[0].move_name for r in env.records]
    assert moves[:3] == ["stay"] * 3 and set(moves[3:]) == {"forward"}
    assert any(r.blocked[0] for r in env.records)  # walked into the cube ahead, and was stopped
    assert set(infos["agent1"]) >= {"fe", "valence", "aa_move_cube1", "ja_cube2", "blocked"}
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_bad_actions_and_agents_are_refused_by_name():
    env = parallel_env("situation1", condition="dp1", seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"actions.agent1: 9 is not a move"):
        env.step({"agent1": 9})
    with pytest.raises(ValueError, match="'cube1' is not an agent"):
        env.step({"cube1": 0})
    with pytest.raises(ValueError, match="pcm_agents: 'agent9'"):
        parallel_env("situation1", pcm_agents=["agent9"])


def test_observations_are_in_the_agents_own_frame():
    own = np.array([0.3, -0.2, 2.5])
    pose = np.array([0.1, 0.4, -1.0])
    rel = to_own_frame(own, pose)
    assert abs(rel[2]) <= np.pi
    back = to_world_frame(own, rel)
    np.testing.assert_allclose(back[:2], pose[:2], atol=1e-15)
    assert np.isclose(np.cos(back[2]), np.cos(pose[2])) and np.isclose(np.sin(back[2]), np.sin(pose[2]))
    ahead = to_own_frame(np.array([0.0, 0.0, np.pi / 2]), np.array([0.0, 1.0, np.pi / 2]))
    np.testing.assert_allclose(ahead, [1.0, 0.0, 0.0], atol=1e-15)
    # look-alikes are reported by track, in their class's slots, never by identity
    env = parallel_env("situation4", condition="fb", seed=0)
    obs, _ = env.reset()
    o = obs["agent1"]
    lookalikes = [e for e, k in enumerate(env.setup.kinds) if k is not None]
    tracked = [e for e in lookalikes if o["seen"][e]]
    assert tracked and all(o["track"][e] >= 0 for e in tracked)
    assert sorted(o["track"][e] for e in tracked) == [o["track"][e] for e in tracked]


def test_pettingzoo_api_test():
    parallel_api_test(parallel_env("situation2", condition="tom", seed=0, pcm_agents=["agent2"]), num_cycles=100)
    parallel_api_test(parallel_env("situation1", condition="dp1", seed=0), num_cycles=100)


def test_pettingzoo_seed_test():
    parallel_seed_test(lambda: parallel_env("situation4", condition="tb", seed=0, pcm_agents=["agent2"]),
                       num_cycles=100)
    env = parallel_env("situation4", condition="tb")
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    assert not np.allclose(a["agent1"]["own_pose"], b["agent1"]["own_pose"])  # the seed is the run's


def test_the_env_doc_example_runs():
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)[0]
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 10
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)
    assert len(ns["env"].records) == ns["env"].setup.iterations
