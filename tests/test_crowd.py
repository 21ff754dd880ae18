"""Beyond two agents: the crowd scenario, its experiment and analysis, and every service with six agents."""

from __future__ import annotations

import asyncio
import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pcm_lib.metrics import joint_attention, mean_joint_attention
from pcm_lib.scenario import build, builtin_path, draw_layout, load_scenario
from services.science.analysis import rebuild
from services.science.experiment import columns, metric_rows, run_experiment
from services.tools.inspection import inspect_table
from services.runtime.bus import open_router
from services.runtime.launcher import Launcher
from services.runtime.procs import free_port
from services.runtime.tick_table import TickTable
from services.runtime.recorder import read_messages
from test_bus import assert_same_trajectory, direct_trajectory, short_scenario, spec

ROOT = Path(__file__).parent.parent
AGENTS = [f"agent{i}" for i in range(1, 7)]


def test_crowd_conditions_take_k_others_into_account():
    sc = load_scenario("crowd")
    assert sc.order == [f"tom{k}" for k in range(6)]
    for k in range(6):
        setup = build(sc, f"tom{k}")
        subject = setup.specs[0]
        assert subject.pred == (k > 0) and subject.dp == 3
        weights = subject.ip[0]
        assert np.count_nonzero(weights[1:]) == k
        np.testing.assert_allclose(weights[1 : 1 + k], 0.075 / (1 + 0.075 * k))
        for i, other in enumerate(setup.specs[1:], start=1):  # each other likes cube 1 and plans at dp 1
            assert other.prefs[i, setup.scene.index("cube1")] == 0.9 and other.dp == 1 and not other.pred
        assert subject.prefs[0, setup.scene.index("cube2")] == 0.9
    assert [p.sign for p in sc.model_predictions] == [-1, 1, 1] and not sc.paper_effects


def test_crowd_layout_keeps_the_others_round_cube1_facing_it():
    sc = load_scenario("crowd")
    setup = build(sc, "tom5")
    c1 = setup.scene.index("cube1")
    for seed in range(10):
        poses = draw_layout(sc, setup.scene, np.random.default_rng(seed))
        d = np.hypot(*(poses[1:6, :2] - poses[c1, :2]).T)
        assert ((d >= 0.2 - 1e-9) & (d <= 0.28 + 1e-9)).all()
        facing = np.arctan2(poses[c1, 1] - poses[1:6, 1], poses[c1, 0] - poses[1:6, 0])
        assert (np.abs(np.angle(np.exp(1j * (poses[1:6, 2] - facing)))) <= np.radians(10) + 1e-9).all()


def test_joint_attention_with_several_others_is_the_mean_and_with_one_the_papers():
    rng = np.random.default_rng(0)
    s, o, cube = rng.normal(size=3), rng.normal(size=(4, 3)), rng.normal(size=2)
    assert mean_joint_attention(s, o[:1], cube) == joint_attention(s, o[0], cube)  # exactly, not approximately
    assert mean_joint_attention(s, o, cube) == pytest.approx(np.mean([joint_attention(s, x, cube) for x in o]))


def test_metric_rows_carry_every_agent():
    poses = {a: [0.1 * i, 0.0, 0.0] for i, a in enumerate(AGENTS)} | {"cube1": [0.0, 0.3, 0.0],
                                                                      "cube2": [0.3, 0.0, 0.0]}
    rows = metric_rows("crowd", "tom1", 0, ["cube1", "cube2"],
                       [{"tick": 0, "entities": poses, "agent1": {"fe": 14.0, "valence": 0.1}}], AGENTS)
    cols = columns(["cube1", "cube2"], AGENTS)
    row = dict(zip(cols, rows[0]))
    assert len(rows[0]) == len(cols) and row["agent6_x"] == pytest.approx(0.5)
    others = np.array([poses[a] for a in AGENTS[1:]])
    assert row["ja_cube1"] == pytest.approx(float(mean_joint_attention(np.array(poses["agent1"]), others,
                                                                       np.array(poses["cube1"]))))


def crowd_file(tmp_path: Path, iterations: int, conditions: list[str] | None = None) -> str:
    """The crowd scenario with fewer iterations (and, given, only some conditions), as a file."""
    text = builtin_path("crowd").read_text().replace("iterations = 70", f"iterations = {iterations}", 1)
    if conditions is not None:
        text = re.sub(r"^order = .*$", f"order = {json.dumps(conditions)}", text, count=1, flags=re.M)
        text = re.sub(r"^paths = .*$", f"paths = {json.dumps(conditions[:2])}", text, count=1, flags=re.M)
        text = re.sub(r"\[conditions\.(\w+)\.agents\.agent1\]\n(?:(?!\[).*\n)*",
                      lambda m: m.group(0) if m.group(1) in conditions else "", text)
    path = tmp_path / f"crowd-{iterations}.toml"
    path.write_text(text)
    return str(path)


def test_experiment_on_the_crowd_writes_every_agent_and_checks_the_models_predictions(tmp_path):
    scenario = crowd_file(tmp_path, 60, ["tom0", "tom5"])
    assert sorted(load_scenario(scenario).conditions) == ["tom0", "tom5"]
    out = tmp_path / "exp"
    run_experiment(scenario, out, trials=2, seed=1, jobs=1, quiet=True)
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert list(rows[0]) == columns(["cube1", "cube2"], AGENTS) and len(rows) == 2 * 2 * 60
    stats = rebuild(out)[0]
    assert stats["paper_comparison"] == []
    assert [(p["metric"], p["sign"]) for p in stats["model_predictions"]] == [("aa_move", -1), ("aa_look", 1),
                                                                              ("ja", 1)]
    for p in stats["model_predictions"]:
        assert np.isfinite(p["ours"]["t"]) and p["ours"]["df"] == 2
    report = (out / "report.md").read_text()
    assert "not from the paper" in report and "paper t" not in report and "valence" in report
    assert (out / "figures" / "crowd_paths.png").stat().st_size > 10_000


def test_crowd_over_zenoh_matches_the_pure_loop_prints_a_compact_table_and_records_all(tmp_path, capsys):
    """Six agents, each in its own process, over Zenoh on loopback."""
    scenario = crowd_file(tmp_path, 6)
    s = spec(tmp_path, scenario, "tom5", 4)
    assert asyncio.run(Launcher(s).run()) == 0
    printed = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(printed) if line.split()[:1] == ["tick"])
    assert printed[head].split() == ["tick"] + AGENTS and printed[head - 1].startswith("# each cell")
    lines = [line.split() for line in printed[head + 1 :] if line.split()[:1] and line.split()[0].isdigit()]
    assert [int(x[0]) for x in lines] == list(range(6))
    rows = json.loads((s.out / "trajectory.json").read_text())
    assert_same_trajectory(rows, direct_trajectory(scenario, "tom5", 4))
    for x, row in zip(lines, rows):  # the cells are each agent's move initial and valence
        assert len(x) == 1 + 2 * 6
        for k, a in enumerate(AGENTS):
            assert x[1 + 2 * k] == row[a]["move"][0] and float(x[2 + 2 * k]) == pytest.approx(row[a]["valence"],
                                                                                               abs=5e-4)
    summary = json.loads((s.out / "summary.json").read_text())
    assert {f"agent:{a}" for a in AGENTS} <= set(summary["processes"]) and summary["ticks_completed"] == 6
    assert len({p["pids"][0] for p in summary["processes"].values()}) == 9  # recorder, perception, world, 6 agents
    msgs = list(read_messages(s.out / "run.mcap"))
    moves = {(json.loads(d)["agent"], json.loads(d)["tick"]) for _, sch, _, d in msgs if sch == "pcm.Move"}
    assert moves == {(a, t) for a in AGENTS for t in range(6)}
    table = inspect_table(s.out / "run.mcap").splitlines()  # pcm inspect: the same compact cells
    assert table[1].split() == ["tick"] + AGENTS
    assert [line.split() for line in table[2:8]] == lines


def test_wide_and_compact_table_lines():
    assert TickTable.header(AGENTS[:4])[0].split()[:3] == ["tick", "agent1.fe", "agent1.valence"]
    wide = TickTable.line(3, [(14.0, 0.05, "stay", 0.1, 0.2), (None, 0.3, "left", 0.0, 0.0)]).split()
    assert wide == ["3", "14.000000", "0.050000", "stay", "0.1000", "0.2000", "(human)", "0.300000", "left",
                    "0.0000", "0.0000"]
    names = [f"agent{i}" for i in range(1, 17)]
    compact = TickTable.line(12, [(14.0, -0.0421, "forward", 0, 0)] * 15 + [(None, None, "absent", 0, 0)])
    assert len(compact) < 5 + 16 * (TickTable.CELL + 1) + 1
    assert compact.split()[:3] == ["12", "f", "-0.042"] and compact.split()[-1] == "-"
    assert TickTable.header(names)[1].split() == ["tick"] + names


def test_bench_bus_runs_sixteen_agents():
    r = subprocess.run([sys.executable, "benchmarks/bench_bus.py", "--agents", "16", "--ticks", "14"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    row = json.loads(r.stdout.strip().splitlines()[-1])
    assert row["agents"] == 16 and row["ticks"] == 4 and row["tick_ms_median"] > 0


def test_a_person_plays_agent4_of_six_while_the_view_draws_all_six_with_a_legend(tmp_path):
    """Real Chromium: the human page for one agent of six, the live view, then its recording replayed."""
    test_web = pytest.importorskip("test_web")
    if not Path(test_web.CHROMIUM).exists():
        pytest.skip("Debian's chromium is not installed")
    from pcm_lib.params import ModelParams

    scenario = crowd_file(tmp_path, 6)
    port, http, http_view, http_replay = free_port(), free_port(), free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = test_web.BusWatch(endpoint, "crowdh")
    cli = [sys.executable, "-m", "services.cli"]
    quiet = {"cwd": ROOT, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    view = subprocess.Popen(cli + ["view", scenario, "--connect", endpoint, "--run-id", "crowdh", "--http-port",
                                   str(http_view)], **quiet)
    run = subprocess.Popen(cli + ["run", scenario, "--condition", "tom5", "--seed", "2", "--connect", endpoint,
                                  "--run-id", "crowdh", "--out", str(tmp_path / "run"), "--human", "agent4",
                                  "--http-port", str(http), "--deadline", "120"], **quiet)
    replay = None
    pw = b = None
    try:
        pw, b = test_web.browser()
        human = b.new_page(viewport={"width": 1200, "height": 640})
        test_web.open_page(human, f"http://127.0.0.1:{http}/", timeout=180)
        test_web.wait_js(human, "window.pcmHuman.state && window.pcmHuman.state.awaiting", 120000)
        state = human.evaluate("window.pcmHuman.state")
        assert state["agent"] == "agent4" and state["tick"] == 3
        assert set(AGENTS) <= set(state["map"])  # its world model holds every agent
        spectator = b.new_page(viewport={"width": 1280, "height": 760})
        test_web.open_page(spectator, f"http://127.0.0.1:{http_view}/", timeout=60)
        spectator.wait_for_function("window.pcmView.frames >= 4", timeout=60000)
        tick = spectator.evaluate("window.pcmView.tick")
        watch.wait(lambda: tick in watch.states)
        test_web.check_drawn(spectator, watch.states[tick].poses)
        legend = spectator.evaluate("Array.from(document.querySelectorAll('#legend .key')).map(e => e.dataset.agent)")
        colours = spectator.evaluate("window.pcmView.colours")
        assert legend == AGENTS and len(set(colours.values())) == 6
        many = spectator.evaluate("Array.from({length: 16}, (_, k) => colourOf(k, 16))")
        assert len(set(many)) == 16 and all(len(c) == 7 and c[0] == "#" for c in many)
        # the person turns left at every remaining tick; the others go on planning
        params = ModelParams()
        for t in range(3, 6):
            test_web.wait_js(human, f"window.pcmHuman.state.tick === {t} && window.pcmHuman.state.awaiting", 120000)
            human.keyboard.press("ArrowLeft")
            watch.wait(lambda: t + 1 in watch.states, 120)
            turned = watch.states[t + 1].poses["agent4"][2] - watch.states[t].poses["agent4"][2]
            assert turned == pytest.approx(np.radians(params.turn_deg))
        spectator.screenshot(path=str(tmp_path / "view_crowd.png"))
        test_web.keep_screenshot(tmp_path / "view_crowd.png")
        assert run.wait(120) == 0
        replay = subprocess.Popen(cli + ["view", "--replay", str(tmp_path / "run" / "run.mcap"), "--http-port",
                                         str(http_replay)], **quiet)
        test_web.open_page(spectator, f"http://127.0.0.1:{http_replay}/", timeout=60)
        spectator.wait_for_function("window.pcmView.frames === 6", timeout=60000)
        test_web.scrub(spectator, 5)  # a replay opens at its first tick
        test_web.check_drawn(spectator, watch.states[5].poses)
        assert spectator.evaluate("document.querySelectorAll('#legend .key').length") == 6
    finally:
        if b is not None:
            b.close()
            pw.stop()
        for p in (run, view, replay):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(30)
        watch.close()
        router.close()
