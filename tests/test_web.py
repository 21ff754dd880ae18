"""The human agent's page and the live view, in real headless Chromium, on a real run over Zenoh."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from pcm_lib import topics
from pcm_lib.messages import Diagnostics, WorldState
from pcm_lib.params import ModelParams
from services.bus import zenoh_config
from services.launcher import free_port, open_router

ROOT = Path(__file__).parent.parent
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")


class BusWatch:
    """World states and diagnostics of a run, from a client session of the test."""

    def __init__(self, endpoint: str, run_id: str):
        self.states: dict[int, WorldState] = {}
        self.diag: dict[tuple[str, int], Diagnostics] = {}
        self.session = zenoh.open(zenoh_config(connect=endpoint))
        self.subs = [
            self.session.declare_subscriber(topics.world_state(run_id), self._state),
            self.session.declare_subscriber(f"{topics.root(run_id)}/agent/*/diagnostics", self._diag),
        ]

    def _state(self, sample):
        st = WorldState.decode(sample.payload.to_bytes())
        self.states[st.tick] = st

    def _diag(self, sample):
        d = Diagnostics.decode(sample.payload.to_bytes())
        self.diag[(d.agent, d.tick)] = d

    def wait(self, predicate, timeout=30.0):
        end = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < end, "timed out"
            time.sleep(0.02)

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def start_run(tmp_path, endpoint, run_id, *extra):
    return subprocess.Popen([sys.executable, "-m", "services.cli", "run", "situation1", "--condition", "dp1",
                             "--seed", "0", "--connect", endpoint, "--run-id", run_id, "--out", str(tmp_path / "run"),
                             *extra], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def keep_screenshot(path: Path) -> None:
    """PCM_UPDATE_SCREENSHOTS=1 refreshes docs/screenshots from the test run."""
    import os

    if os.environ.get("PCM_UPDATE_SCREENSHOTS") == "1":
        (ROOT / "docs" / "screenshots").mkdir(exist_ok=True)
        shutil.copy(path, ROOT / "docs" / "screenshots" / path.name)


def wait_js(page, expr, timeout=30000):
    try:
        page.wait_for_function(expr, timeout=timeout)
    except Exception:
        raise AssertionError(f"{expr} never held; page state {page.evaluate('window.pcmHuman && window.pcmHuman.state')}")


def open_page(page, url, timeout=30.0):
    """Go to a service's page, waiting for its server to come up."""
    end = time.monotonic() + timeout
    while True:
        try:
            page.goto(url)
            return
        except Exception:
            assert time.monotonic() < end, f"{url} never answered"
            time.sleep(0.2)


def browser():
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    return pw, pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)


def test_human_page_moves_the_agent_and_its_valence_reaches_the_other(tmp_path):
    port, http = free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "human1")
    run = start_run(tmp_path, endpoint, "human1", "--human", "agent1", "--http-port", str(http), "--deadline", "60")
    pw = b = None
    try:
        pw, b = browser()
        page = b.new_page(viewport={"width": 1200, "height": 640})
        open_page(page, f"http://127.0.0.1:{http}/")
        # the first 3 iterations hold the agents; then the person is asked
        try:
            page.wait_for_function("window.pcmHuman.state && window.pcmHuman.state.awaiting", timeout=30000)
        except Exception:
            raise AssertionError(f"page state {page.evaluate('window.pcmHuman.state')}; bus ticks {sorted(watch.states)}")
        state = page.evaluate("window.pcmHuman.state")
        t0 = state["tick"]
        assert t0 == 3 and page.evaluate("window.pcmHuman.drawnFaces") > 0  # the cube in front is drawn
        assert "cube2" in {v["name"] for v in state["view"]}
        page.keyboard.press("ArrowLeft")
        watch.wait(lambda: t0 + 1 in watch.states)
        wait_js(page, f"window.pcmHuman.state.tick === {t0 + 1} && window.pcmHuman.state.awaiting")
        for _ in range(3):
            page.keyboard.press("+")
        wait_js(page, "Math.abs(window.pcmHuman.state.valence - 0.3) < 1e-9")
        page.keyboard.press("ArrowUp")
        watch.wait(lambda: t0 + 2 in watch.states)
        p0, p1, p2 = (watch.states[t].poses["agent1"] for t in (t0, t0 + 1, t0 + 2))
        params = ModelParams()
        assert p1[2] - p0[2] == pytest.approx(math.radians(params.turn_deg)) and p1[:2] == pytest.approx(p0[:2])
        step = math.hypot(p2[0] - p1[0], p2[1] - p1[1])
        assert step == pytest.approx(params.step_m, abs=1e-9)
        assert math.atan2(p2[1] - p1[1], p2[0] - p1[0]) == pytest.approx(p1[2])
        # the valence set on the page is what the other agent hears at the next tick
        watch.wait(lambda: ("agent2", t0 + 2) in watch.diag)
        assert watch.diag[("agent2", t0 + 2)].heard["agent1"] == pytest.approx(0.3)
        page.screenshot(path=str(tmp_path / "human.png"))
        keep_screenshot(tmp_path / "human.png")
    finally:
        if b is not None:
            b.close()
            pw.stop()
        run.terminate()
        run.wait(30)
        watch.close()
        router.close()


def pixel(page, canvas_id, x, y):
    return page.evaluate(f"""() => Array.from(document.getElementById('{canvas_id}').getContext('2d')
        .getImageData({int(round(x))}, {int(round(y))}, 1, 1).data)""")


def check_drawn(page, poses):
    drawn = page.evaluate("window.pcmView.drawn")
    assert set(drawn) == set(poses)
    for name, pose in poses.items():
        assert drawn[name]["world"] == pytest.approx(list(pose), abs=1e-12)
        r, g, b, _ = pixel(page, "arena", *drawn[name]["px"])
        assert (r, g, b) != (255, 255, 255), f"{name} not drawn at {drawn[name]['px']}"


def test_live_view_draws_every_body_at_its_true_position_and_replays(tmp_path):
    port, http, http2 = free_port(), free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "view1")
    view = subprocess.Popen([sys.executable, "-m", "services.cli", "view", "situation1", "--connect", endpoint,
                             "--run-id", "view1", "--http-port", str(http)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = replay = None
    pw = b = None
    try:
        pw, b = browser()
        page = b.new_page(viewport={"width": 1280, "height": 700})
        open_page(page, f"http://127.0.0.1:{http}/")
        run = start_run(tmp_path, endpoint, "view1", "--clock", "realtime", "--period", "0.1")
        page.wait_for_function("window.pcmView.frames >= 20", timeout=60000)
        tick = page.evaluate("window.pcmView.tick")
        watch.wait(lambda: tick in watch.states)
        check_drawn(page, watch.states[tick].poses)
        page.screenshot(path=str(tmp_path / "view.png"))
        keep_screenshot(tmp_path / "view.png")
        # real time: a tick in which an agent's move came after its period is honestly not completed (exit 1)
        assert run.wait(60) in (0, 1)
        assert json.loads((tmp_path / "run" / "summary.json").read_text())["ticks_completed"] == 70
        # replay the recording, and scrub to tick 10
        replay = subprocess.Popen([sys.executable, "-m", "services.cli", "view", "--replay",
                                   str(tmp_path / "run" / "run.mcap"), "--http-port", str(http2)], cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        open_page(page, f"http://127.0.0.1:{http2}/")
        page.wait_for_function("window.pcmView.frames === 70", timeout=30000)
        page.evaluate("""() => { const s = document.getElementById('slider'); s.value = 10;
                                 s.dispatchEvent(new Event('input')); }""")
        assert page.evaluate("window.pcmView.tick") == 10
        check_drawn(page, watch.states[10].poses)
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


def test_a_scripted_human_is_indistinguishable_from_an_agent_making_the_same_moves(tmp_path):
    """Same scenario and seed: once with agent1's mind, once with a person replaying its moves and
    valences.  The world, perception and the other agent see exactly the same messages."""
    import asyncio

    from services.launcher import run_inproc
    from services.node import RunSpec

    def capture():
        seen = []
        return seen, lambda key, payload: seen.append((key, payload))

    spec = RunSpec("situation3", "def", 2, "same", tmp_path / "a")
    a, tap_a = capture()
    assert asyncio.run(run_inproc(spec, quiet=True, record=False, taps=[tap_a]))[0] == 0
    moves = {json.loads(p)["tick"]: json.loads(p)["move"] for k, p in a if k == topics.move("same", "agent1")}
    vals = {json.loads(p)["tick"]: json.loads(p)["valence"] for k, p in a if k == topics.valence("same", "agent1")}
    script = [(moves[t], vals[t]) for t in range(70)]
    b, tap_b = capture()
    assert asyncio.run(run_inproc(spec, quiet=True, record=False, scripts={"agent1": script}, taps=[tap_b]))[0] == 0

    def heard_by_others(msgs):  # everything but agent1's diagnostics (only recorders read those)
        return [(k, p) for k, p in msgs if k != topics.diagnostics("same", "agent1")]

    assert heard_by_others(a) == heard_by_others(b)
    assert any(k == topics.diagnostics("same", "agent2") for k, _ in b)
