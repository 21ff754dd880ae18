"""World.reset/step, the one tick of every loop, and the Trajectory fed from messages."""

from __future__ import annotations


import numpy as np
import pytest

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, MoveMsg, ValenceMsg, WorldState
from pcm_lib.scenario import build, draw_layout, load_scenario
from pcm_lib.trajectory import Trajectory, layout_rng
from pcm_lib.world import SceneEvent, World


def situation(name: str, condition: str):
    sc = load_scenario(name)
    setup = build(sc, condition)
    return setup, draw_layout(sc, setup.scene, layout_rng(0))


def test_a_step_moves_agents_in_index_order_and_blocks_a_move_into_a_body():
    setup, initial = situation("situation1", "dp1")
    poses = initial.copy()
    poses[0] = [0.0, 0.0, 0.0]
    poses[1] = [0.2, 0.0, np.pi]  # agent2 straight ahead of agent1, facing it
    world = World(setup.scene, poses, (), iterations=3)
    now = world.reset()
    assert now.tick == 0 and not now.over and (now.poses == poses).all()
    # agent1 moves first: forward, then agent2 forward into the place agent1 now holds
    step = world.step({"agent2": "forward", "agent1": world.moves.index("forward")})
    assert step.acted == ("agent1", "agent2")
    assert step.next.tick == 1 and world.poses[0, 0] > 0.0
    assert "agent2" in step.blocked and (world.poses[1, :2] == poses[1, :2]).all()
    # an agent without a move stays, and is neither acting nor blocked
    before = world.poses.copy()
    step = world.step({"agent1": "left"})
    assert step.acted == ("agent1",) and step.blocked == () and (world.poses[1] == before[1]).all()
    with pytest.raises(ValueError, match="'cube1' is not an agent"):
        world.step({"cube1": "stay"})
    with pytest.raises(ValueError, match="unknown move 'fly'"):
        world.step({"agent1": "fly"})


def test_every_move_resolves_as_the_move_rules_resolve_it():
    """resolve_move's shortcut (no translation: never blocked) against resolve_moves for every move."""
    setup, initial = situation("crowd", "tom0")
    world = World(setup.scene, initial)
    rng = np.random.default_rng(3)
    outcomes = set()
    for _ in range(200):
        world.poses = np.column_stack([rng.uniform(-0.25, 0.25, (len(initial), 2)),
                                       rng.choice([-0.0, 0.0, -np.pi, 1.0], len(initial))])
        world.poses[rng.random(world.poses.shape) < 0.1] = rng.choice([-0.0, 0.0])  # signed zeros anywhere
        for agent in range(setup.scene.n_agents):
            for move in range(len(world.moves)):
                got, want = world.resolve_move(agent, move), world.resolve_move_reference(agent, move)
                assert got.blocked == want.blocked and got.pose.tobytes() == want.pose.tobytes()
                outcomes.add((world.moves.names[move], got.blocked))
    assert ("forward", True) in outcomes and ("forward", False) in outcomes and ("left", False) in outcomes


def test_events_open_their_tick_and_none_fires_once_the_run_is_over():
    setup, initial = situation("situation1", "dp1")
    events = (SceneEvent(0, "hold", (0,), duration=2), SceneEvent(1, "turn", (2,), angle_rad=0.5),
              SceneEvent(2, "swap", (2, 3)))
    world = World(setup.scene, initial, events, iterations=2)
    now = world.reset()
    assert now.held == {0} and now.events == ("hold",)
    now = world.step({}).next
    assert now.tick == 1 and now.held == {0} and now.events == ("turn",)
    assert now.poses[2, 2] == pytest.approx(initial[2, 2] + 0.5)
    now = world.step({}).next
    assert now.over and now.events == () and now.held == frozenset()
    assert (now.poses[2, :2] == initial[2, :2]).all()  # the swap at tick 2 is past the run's end
    again = world.reset()
    assert (again.poses[2] == initial[2]).all() and again.events == ("hold",)


def test_the_trajectory_keeps_only_what_each_sender_may_say():
    run = "r1"
    names = ("agent1", "agent2", "cube1")
    traj = Trajectory(agents=["agent1", "agent2"])

    def state(tick, **kw):
        return WorldState.make(run_id=run, tick=tick, sender=kw.pop("sender", "world"),
                               poses={n: (float(i), 0.0, 0.0) for i, n in enumerate(names)}, **kw).encode()

    assert traj.feed(topics.world_state(run), state(0))
    assert not traj.feed(topics.world_state(run), state(1, sender="agent1"))  # only the world speaks for it
    assert not traj.feed(topics.world_state(run), b"{not json")
    # agent2 is a person: its move and valence, no diagnostics
    assert traj.feed(topics.move(run, "agent2"), MoveMsg.make(run_id=run, tick=0, sender="agent2", agent="agent2",
                                                              move="left").encode())
    assert traj.feed(topics.valence(run, "agent2"), ValenceMsg.make(run_id=run, tick=0, sender="agent2",
                                                                    agent="agent2", valence=0.25).encode())
    # an impostor's move on agent1's key
    assert not traj.feed(topics.move(run, "agent1"), MoveMsg.make(run_id=run, tick=0, sender="agent2",
                                                                  agent="agent1", move="back").encode())
    diag = Diagnostics.make(run_id=run, tick=0, sender="agent1", agent="agent1", fe=3.5, plan_fe=3.0, valence=-0.5,
                            e_pos=0.1, e_neg=0.6, move="forward", mu=[], sigma=[], prefs=[], believed={})
    assert traj.feed(topics.diagnostics(run, "agent1"), diag.encode())
    # a mind's own move message says nothing its diagnostics did not
    traj.feed(topics.valence(run, "agent1"), ValenceMsg.make(run_id=run, tick=0, sender="agent1", agent="agent1",
                                                             valence=0.9).encode())
    assert not traj.ticks[0].ended
    traj.feed(topics.world_state(run), state(1, acted=["agent1", "agent2"], blocked=["agent1"], down=["recorder"]))
    tk = traj.ticks[0]
    assert tk.ended and tk.acted == ("agent1", "agent2") and tk.blocked == ("agent1",) and tk.down == ("recorder",)
    row = traj.json_row(0)
    assert row["agent1"] == {"fe": 3.5, "valence": -0.5, "move": "forward"}
    assert row["agent2"] == {"fe": None, "valence": 0.25, "move": "left"}
    assert row["entities"]["cube1"] == [2.0, 0.0, 0.0] and set(row["poses"]) == {"agent1", "agent2"}
    assert traj.json_row(1)["agent1"] is None  # nothing heard of agent1 at tick 1
    assert len(traj) == 2 and traj.poses.shape == (2, 3, 3) and np.isnan(traj.fe[1]).all()
    traj.feed(topics.world_state(run), state(2, done=True))
    assert traj.done and traj.length == 2 and traj.ticks[1].ended and len(traj) == 2
    # another run's message on this run's key is dropped; every drop is counted by why
    assert not traj.feed(topics.move(run, "agent2"), MoveMsg.make(run_id="r2", tick=1, sender="agent2",
                                                                  agent="agent2", move="left").encode())
    assert traj.ticks[1].agents.get("agent2") is None or traj.ticks[1].agents["agent2"].move != "left"
    assert traj.rejected == {"a world state from 'agent1'": 1,
                             "a move on pcm/r1/agent/agent1/move from 'agent2' for 'agent1'": 1,
                             "a move of run 'r2' on pcm/r1/agent/agent2/move": 1,
                             **{k: 1 for k in traj.rejected if k.startswith("malformed: ")}}
    assert sum(1 for k in traj.rejected if k.startswith("malformed: ")) == 1


def test_a_recorded_run_and_the_pure_loop_give_one_table():
    """The same tick records through messages and through ``add`` give the same rows (notebook table)."""
    setup, initial = situation("situation2", "tom")
    setup = setup.model_copy(update={"iterations": 4})
    import pcm_lib.simulation as simulation

    records = simulation.run(setup, initial, 0)
    pure = Trajectory.of_records(setup, 0, initial, records)
    heard = Trajectory(setup, 0, initial)
    names = setup.scene.names
    blocked: list[str] = []  # the previous tick's, as the next state says
    for rec in records:
        heard.add_message(WorldState.make(run_id="r", tick=rec.tick, sender="world",
                                          poses={n: tuple(map(float, p)) for n, p in zip(names, rec.poses)},
                                          acted=list(pure.agents) if rec.tick else [], blocked=blocked,
                                          held=[names[i] for i in sorted(rec.held)], events=rec.events))
        blocked = [a for a, b in zip(pure.agents, rec.blocked) if b]
        for a, d in zip(pure.agents, rec.decisions):
            heard.add_message(Diagnostics.make(run_id="r", tick=rec.tick, sender=a, agent=a, fe=d.fe,
                                               plan_fe=d.plan_fe, valence=d.valence, e_pos=d.e_pos, e_neg=d.e_neg,
                                               move=d.move_name, mu=[], sigma=[], prefs=[], believed={}))
    heard.add_message(WorldState.make(run_id="r", tick=4, sender="world", poses={n: (0.0, 0.0, 0.0) for n in names},
                                      acted=list(pure.agents), blocked=blocked, done=True))
    assert heard.json_rows() == pure.json_rows()
    assert heard.rows() == pure.rows()
    assert heard.ticks[3] == pure.ticks[3]  # what the tick holds (how it arrived, AgentTick.heard, aside)
