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
from services.runtime.bus import open_router, zenoh_config
from services.runtime.procs import free_port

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


def start_run(tmp_path, endpoint, run_id, *extra, scenario="situation1", stdout=subprocess.DEVNULL):
    return subprocess.Popen([sys.executable, "-m", "services.cli", "run", str(scenario), "--condition", "dp1",
                             "--seed", "0", "--connect", endpoint, "--run-id", run_id, "--out", str(tmp_path / "run"),
                             *extra], cwd=ROOT, stdout=stdout, stderr=subprocess.DEVNULL, text=True)


def short_situation1(tmp_path, iterations):
    """Situation 1 with fewer iterations, as a scenario file."""
    text = (ROOT / "pcm_lib" / "scenarios" / "situation1.toml").read_text()
    assert "iterations = 70" in text
    path = tmp_path / "short.toml"
    path.write_text(text.replace("iterations = 70", f"iterations = {iterations}", 1))
    return path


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
        state = page.evaluate("window.pcmHuman ? window.pcmHuman.state : window.pcmView && window.pcmView.statusText")
        raise AssertionError(f"{expr} never held; page state {state}")


def start_view(*args: str) -> subprocess.Popen:
    """``pcm view ARGS`` as its own process, its output discarded."""
    return subprocess.Popen([sys.executable, "-m", "services.cli", "view", *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def open_page(page, url, timeout=90.0):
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
        page = b.new_page(viewport={"width": 1200, "height": 860})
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
        # what each move did: turned, moved, and, walking into the cube ahead, blocked by it
        wait_js(page, f"window.pcmHuman.state.outcomes.some(o => o.tick === {t0 + 1})")
        outcomes = {o["tick"]: o for o in state_of(page)["outcomes"]}
        assert outcomes[t0]["result"] == "turned" and outcomes[t0 + 1]["result"] == "moved"
        page.keyboard.press("ArrowRight")
        tick = t0 + 3
        for _ in range(25):
            wait_tick(page, watch, tick)
            last = state_of(page)["outcomes"][-1]
            if last["result"] == "blocked":
                break
            page.keyboard.press("ArrowUp")
            tick += 1
        assert last["result"] == "blocked" and last["by"] == ["cube2"], state_of(page)["outcomes"]
        before, after = watch.states[last["tick"]].poses["agent1"], watch.states[last["tick"] + 1].poses["agent1"]
        assert after == pytest.approx(before)  # the world did block it
        assert "agent1" in watch.states[last["tick"] + 1].blocked
        assert f"tick {last['tick']}: forward: blocked by cube2" in page.inner_text("#outcomes")
        # what the agent likes, from its scenario, and the bodies coloured by it
        prefs = page.inner_text("#prefs")
        assert "cube1\t0.75\tlike" in prefs and "cube2\t0.10\tdislike a lot" in prefs, prefs
        assert page.evaluate("window.pcmHuman.fovColours")["cube2"] == "#d03a2a"  # disliked: red
        fov = page.evaluate("""() => { const c = document.getElementById('fov'), s = window.pcmHuman.state;
            return {left: 3, horizon: 0.4 * c.height}; }""")
        sky = pixel(page, "fov", fov["left"], fov["horizon"] - 8)
        floor = pixel(page, "fov", fov["left"], fov["horizon"] + 8)
        assert sky[:3] == [238, 244, 251] and floor[:3] == [239, 233, 223], (sky, floor)
        # the belief map has a scale, and no label leaves the canvas
        scale = page.evaluate("window.pcmHuman.scale")
        assert scale["metres"] > 0 and scale["px"] > 20
        width = page.evaluate("document.getElementById('map').width")
        for name, (x0, y0, x1, y1) in page.evaluate("window.pcmHuman.mapLabels").items():
            assert 0 <= x0 and x1 <= width and 0 <= y0, name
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
    view = start_view("situation1", "--connect", endpoint, "--run-id", "view1", "--http-port", str(http))
    run = replay = None
    pw = b = None
    try:
        pw, b = browser()
        page = b.new_page(viewport={"width": 1500, "height": 1150})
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
        replay = start_view("--replay", str(tmp_path / "run" / "run.mcap"), "--http-port", str(http2))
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

    from services.runtime.inproc import run_inproc
    from services.runtime.node import RunSpec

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

    def heard_by_others(msgs):  # everything but agent1's diagnostics and mind (only recorders and spectators read those)
        return [(k, p) for k, p in msgs if k not in (topics.diagnostics("same", "agent1"), topics.mind("same", "agent1"))]

    assert heard_by_others(a) == heard_by_others(b)
    assert any(k == topics.diagnostics("same", "agent2") for k, _ in b)


# --- the human page: what a person sees is clear and true ------------------------------------------


class StatusWatch(BusWatch):
    """BusWatch, plus every service's status."""

    def __init__(self, endpoint: str, run_id: str):
        super().__init__(endpoint, run_id)
        from pcm_lib.messages import Status

        self.statuses: list = []
        self.subs.append(self.session.declare_subscriber(
            f"{topics.root(run_id)}/status/*", lambda s: self.statuses.append(Status.decode(s.payload.to_bytes()))))


RECORD_JS = """(() => { window.pcmHistory = []; window.pcmSockets = 0; const W = window.WebSocket;
  window.WebSocket = function (...a) { window.pcmSockets++; const ws = new W(...a);
    ws.addEventListener("message", (ev) => { const s = JSON.parse(ev.data);
      if (!s.error) window.pcmHistory.push({tick: s.tick, queued: s.queued, awaiting: s.awaiting}); });
    return ws; };
  window.WebSocket.prototype = W.prototype;
  Object.assign(window.WebSocket, {OPEN: 1, CONNECTING: 0, CLOSING: 2, CLOSED: 3});
})();"""


def state_of(page):
    return page.evaluate("window.pcmHuman.state")


def wait_tick(page, watch, tick):
    """The page asks for the move of ``tick``."""
    wait_js(page, f"window.pcmHuman.state && window.pcmHuman.state.tick === {tick} && window.pcmHuman.state.awaiting")


def test_a_busy_http_port_fails_the_run_at_start_with_one_line(tmp_path):
    import socket

    port = free_port()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        r = subprocess.run([sys.executable, "-m", "services.cli", "run", "situation1", "--human", "agent1",
                            "--http-port", str(port), "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert r.stderr.strip() == f"error: --http-port {port}: 127.0.0.1:{port} is already in use"
        assert not (tmp_path / "run" / "summary.json").exists()  # nothing was started
        # the human service alone: the same line, and it never announced itself alive
        rport = free_port()
        router = open_router(rport)
        try:
            watch = StatusWatch(f"tcp/127.0.0.1:{rport}", "busy")
            alive = []
            watch.subs.append(watch.session.liveliness().declare_subscriber(
                topics.all_alive("busy"), lambda s: alive.append(str(s.key_expr))))
            r = subprocess.run([sys.executable, "-m", "services.cli", "human", "situation1", "--agent", "agent1",
                                "--connect", f"tcp/127.0.0.1:{rport}", "--run-id", "busy", "--http-port", str(port)],
                               cwd=ROOT, capture_output=True, text=True, timeout=120)
            assert r.returncode == 2, r.stderr
            assert r.stderr.strip().splitlines()[-1] == f"error: --http-port {port}: 127.0.0.1:{port} is already in use"
            assert len(r.stderr.strip().splitlines()) == 1
            assert alive == []
            watch.close()
        finally:
            router.close()


def test_the_first_deadline_starts_when_the_person_opens_the_page_and_a_late_move_times_out(tmp_path):
    port, http = free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = StatusWatch(endpoint, "late")
    run = start_run(tmp_path, endpoint, "late", "--human", "agent1", "--http-port", str(http), "--deadline", "1.5")
    pw = b = None
    try:
        watch.wait(lambda: any(st.service == "agent1" and st.state == "waiting" for st in watch.statuses), 60)
        time.sleep(4.5)  # three deadlines pass with nobody at the page: the world must still be at tick 3
        assert max(watch.states) == 3
        pw, b = browser()
        page = b.new_page(viewport={"width": 1200, "height": 900})
        open_page(page, f"http://127.0.0.1:{http}/")
        wait_tick(page, watch, 3)
        st = state_of(page)
        assert st["seconds_left"] is not None and st["seconds_left"] > 0.5
        assert "Your move for tick 3" in page.inner_text("#banner")
        # nothing pressed: the deadline passes, the world goes on without the person, and the page says so
        watch.wait(lambda: 4 in watch.states)
        assert "agent1" not in watch.states[4].acted
        wait_js(page, "window.pcmHuman.state.outcomes.some(o => o.tick === 3 && o.result === 'timed out')")
        assert "tick 3: timed out" in page.inner_text("#outcomes")
    finally:
        if b is not None:
            b.close()
            pw.stop()
        run.terminate()
        run.wait(30)
        watch.close()
        router.close()


def test_two_tabs_show_the_services_valence_slider_keys_move_the_slider_one_move_per_tick(tmp_path):
    port, http = free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "tabs")
    run = start_run(tmp_path, endpoint, "tabs", "--human", "agent1", "--http-port", str(http), "--deadline", "60")
    pw = b = None
    try:
        pw, b = browser()
        a, bb = (b.new_page(viewport={"width": 1200, "height": 900}) for _ in range(2))
        for page in (a, bb):
            page.add_init_script(RECORD_JS)
            open_page(page, f"http://127.0.0.1:{http}/")
        wait_tick(a, watch, 3)
        wait_tick(bb, watch, 3)
        # one truth: tab A sets 0.3, tab B shows it and its '+' goes on from there; both sliders agree
        for _ in range(3):
            a.keyboard.press("+")
        for page in (a, bb):
            wait_js(page, "Math.abs(window.pcmHuman.state.valence - 0.3) < 1e-9")
        bb.keyboard.press("+")
        for page in (a, bb):
            wait_js(page, "Math.abs(window.pcmHuman.state.valence - 0.4) < 1e-9")
            assert float(page.input_value("#valence")) == pytest.approx(0.4)
            assert page.inner_text("#valence-value") == "0.40"
        # arrow keys on the focused slider move the slider, not the agent
        a.focus("#valence")
        a.keyboard.press("ArrowRight")
        for page in (a, bb):
            wait_js(page, "Math.abs(window.pcmHuman.state.valence - 0.45) < 1e-9")
        assert not any("move" in c for c in a.evaluate("window.pcmHuman.sent"))
        assert state_of(a)["tick"] == 3 and state_of(a)["awaiting"] and 4 not in watch.states
        a.evaluate("document.activeElement.blur()")
        # key auto-repeat is one move: holding the key down sends one
        for _ in range(15):
            a.keyboard.down("ArrowLeft")
        a.keyboard.up("ArrowLeft")
        wait_tick(a, watch, 4)
        assert [c for c in a.evaluate("window.pcmHuman.sent") if "move" in c] == [{"move": "left"}]
        p3, p4 = watch.states[3].poses["agent1"], watch.states[4].poses["agent1"]
        assert p4[2] - p3[2] == pytest.approx(math.radians(ModelParams().turn_deg))
        # two deliberate moves at once: this tick takes the first, the second waits, shown as queued, for the next
        a.evaluate("() => { const b = document.getElementById('move-right'); b.click(); b.click(); }")
        wait_tick(a, watch, 6)
        hist = a.evaluate("window.pcmHistory")
        assert any(h["queued"] == "right" and h["tick"] == 4 for h in hist), hist
        assert state_of(a)["queued"] is None
        p5, p6 = watch.states[5].poses["agent1"], watch.states[6].poses["agent1"]
        assert p5[2] == pytest.approx(p4[2] - math.radians(40)) and p6[2] == pytest.approx(p4[2] - math.radians(80))
        outcomes = {o["tick"]: o for o in state_of(a)["outcomes"]}
        assert outcomes[4]["result"] == "turned" and outcomes[5]["result"] == "turned"
        assert outcomes[2]["result"] == "held"
        assert "tick 5: right: turned 40° right" in a.inner_text("#outcomes")
    finally:
        if b is not None:
            b.close()
            pw.stop()
        run.terminate()
        run.wait(30)
        watch.close()
        router.close()


def test_after_the_run_the_page_says_finished_with_its_outputs_and_stops_quietly(tmp_path):
    port, http = free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "fin")
    run = start_run(tmp_path, endpoint, "fin", "--human", "agent1", "--http-port", str(http), "--deadline", "60",
                    scenario=short_situation1(tmp_path, 6), stdout=subprocess.PIPE)
    pw = b = None
    errors: list[str] = []
    try:
        pw, b = browser()
        page = b.new_page(viewport={"width": 1200, "height": 900})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.add_init_script(RECORD_JS)
        open_page(page, f"http://127.0.0.1:{http}/")
        for t in (3, 4, 5):
            wait_tick(page, watch, t)
            page.keyboard.press("ArrowUp")
        wait_js(page, "window.pcmHuman.state.finished !== null")
        assert run.wait(60) == 0
        out = run.stdout.read()
        assert f"# router {endpoint}; watch live: pcm view" in out and "--run-id fin" in out
        assert "Run finished" in page.inner_text("#banner")
        box = page.inner_text("#finished-box")
        assert "finished after 6 ticks" in box and str(tmp_path / "run") in box and "pcm view --replay" in box
        assert (tmp_path / "run" / "run.mcap").exists()
        outcomes = state_of(page)["outcomes"]
        assert [o["tick"] for o in outcomes] == [0, 1, 2, 3, 4, 5]  # the last move's outcome is told too
        # the service is gone: no reconnect loop, and a click or key sends nothing on a dead socket
        page.keyboard.press("ArrowUp")
        page.evaluate("document.getElementById('move-forward').disabled = false")
        page.click("#move-forward")
        page.wait_for_timeout(2500)
        assert page.evaluate("window.pcmSockets") == 1
        assert page.evaluate("window.pcmHuman.dropped") >= 2
        assert "Run finished" in page.inner_text("#banner")
        assert errors == []
        page.screenshot(path=str(tmp_path / "human-finished.png"))
        keep_screenshot(tmp_path / "human-finished.png")
    finally:
        if b is not None:
            b.close()
            pw.stop()
        if run.poll() is None:
            run.terminate()
            run.wait(30)
        watch.close()
        router.close()


# --- pcm view: one clear line for each wrong argument, and one run followed at a time ---------------


@pytest.mark.parametrize("case", ["empty dir", "not mcap", "mcap of no run", "dead port", "missing"])
def test_view_refuses_a_bad_replay_or_a_dead_router_in_one_line(tmp_path, case):
    from services.runtime.recorder import McapLog

    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.mcap").write_text("not a recording\n")
    log = McapLog(tmp_path / "other.mcap")
    log.write("something/else", b'{"a": 1}')
    log.close()
    dead = free_port()
    empty, notes, other, nothing = (tmp_path / n for n in ("empty", "notes.mcap", "other.mcap", "nothing"))
    args, expected = {
        "empty dir": (["--replay", str(empty)], f"error: --replay {empty}: a directory without a run.mcap"),
        "not mcap": (["--replay", str(notes)], f"error: --replay {notes}: not a pcm recording"),
        "mcap of no run": (["--replay", str(other)], f"error: --replay {other}: not a pcm recording (no world state"),
        "dead port": (["--connect", f"tcp/127.0.0.1:{dead}"],
                      f"error: --connect tcp/127.0.0.1:{dead}: no Zenoh router answers there"),
        "missing": (["--replay", str(nothing)], f"error: --replay {nothing}: no such file or directory"),
    }[case]
    r = subprocess.run([sys.executable, "-m", "services.cli", "view", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith(expected), r.stderr


def test_live_view_follows_the_first_run_it_sees_says_so_and_replays_a_run_directory(tmp_path):
    port, http, http2 = free_port(), free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "first")
    short = short_situation1(tmp_path, 8)
    view = start_view("--connect", endpoint, "--http-port", str(http))
    runs, replay = [], None
    pw = b = None
    try:
        pw, b = browser()
        page = b.new_page(viewport={"width": 1280, "height": 700})
        open_page(page, f"http://127.0.0.1:{http}/")
        wait_js(page, "document.getElementById('run').textContent.startsWith('waiting for a run')")
        runs.append(start_run(tmp_path, endpoint, "first", "--clock", "realtime", "--period", "0.05", scenario=short))
        # real time: a tick whose move came after its period is honestly not completed (exit 1); both runs play out
        assert runs[0].wait(60) in (0, 1)
        assert json.loads((tmp_path / "run" / "summary.json").read_text())["ticks_completed"] == 8
        runs.append(subprocess.Popen([sys.executable, "-m", "services.cli", "run", "situation2", "--seed", "3",
                                      "--connect", endpoint, "--run-id", "second", "--clock", "realtime", "--period",
                                      "0.05", "--out", str(tmp_path / "second")], cwd=ROOT,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        assert runs[1].wait(90) in (0, 1)
        assert json.loads((tmp_path / "second" / "summary.json").read_text())["ticks_completed"] == 70
        wait_js(page, "window.pcmView.frames === 8")
        assert page.inner_text("#run") == "first (the first run seen)"
        page.evaluate("""() => { const s = document.getElementById('slider'); s.value = 5;
                                 s.dispatchEvent(new Event('input')); }""")
        check_drawn(page, watch.states[5].poses)  # situation 1's bodies, none of situation 2's
        # a run's directory replays its run.mcap
        replay = start_view("--replay", str(tmp_path / "run"), "--http-port", str(http2))
        open_page(page, f"http://127.0.0.1:{http2}/")
        wait_js(page, "window.pcmView.frames === 8")
        assert page.inner_text("#run") == "first"
    finally:
        if b is not None:
            b.close()
            pw.stop()
        for p in (*runs, view, replay):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(30)
        watch.close()
        router.close()


def test_move_outcome_names_what_a_move_did_from_the_poses_alone():
    from pcm_lib.moves import MoveSet
    from services.agent.person_page import move_outcome

    p = ModelParams()
    moves = MoveSet.from_params(p)
    start = [0.0, 0.0, 0.0]
    cube = ([[0.08, 0.0], [1.0, 1.0]], [0.03, 0.03], ["cube1", "cube2"])  # cube1 right ahead

    def outcome(move, after):
        return move_outcome(move, start, after, moves, 0.05, *cube)

    assert outcome("forward", [p.step_m, 0.0, 0.0])["result"] == "moved"
    turned = outcome("left", [0.0, 0.0, math.radians(p.turn_deg)])
    assert turned["result"] == "turned" and turned["text"] == f"left: turned {p.turn_deg:.0f}° left"
    hit = outcome("forward", start)
    assert hit["result"] == "blocked" and hit["by"] == ["cube1"]
    assert outcome(None, start)["result"] == "timed out"
    assert outcome("forward", [0.5, 0.5, 1.0])["result"] == "moved by the scene"
    assert outcome("stay", start)["result"] == "stayed"


# --- the terminal table: what a person expressed ----------------------------------------------------


def test_the_tick_table_prints_what_a_person_expressed_in_whatever_order_it_arrives(capsys):
    """A person's move may arrive before its valence (two subscriptions): the line waits for both;
    a person that sent nothing in time is "timed out", with '-' for the valence it never expressed."""
    from pcm_lib.messages import MoveMsg, ValenceMsg
    from services.runtime.tick_table import TickTable

    table = TickTable(["agent1", "agent2"], humans=("agent1",))
    run = "tt"
    poses = {"agent1": (0.0, 0.0, 0.0), "agent2": (0.5, 0.0, 3.14), "cube1": (0.2, 0.2, 0.0)}

    def state(t, acted):
        table.feed(topics.world_state(run), WorldState.make(run_id=run, tick=t, sender="world", poses=poses,
                                                            acted=acted).encode())

    def agent2(t):
        table.feed(topics.diagnostics(run, "agent2"), Diagnostics.make(
            run_id=run, tick=t, sender="agent2", agent="agent2", fe=14.25, plan_fe=14.0, valence=-0.125, e_pos=0.0,
            e_neg=0.125, move="left", mu=[0.5] * 3, sigma=[0.5] * 3, prefs=[[0.5] * 3] * 2,
            believed=poses).encode())

    def person(t, move=None, valence=None):
        common = dict(run_id=run, tick=t, sender="agent1", agent="agent1")
        if move is not None:
            table.feed(topics.move(run, "agent1"), MoveMsg.make(**common, move=move).encode())
        if valence is not None:
            table.feed(topics.valence(run, "agent1"), ValenceMsg.make(**common, valence=valence).encode())

    capsys.readouterr()
    state(0, [])
    agent2(0)
    person(0, move="forward")  # the move first: the line must wait for the valence
    assert table.printed == -1
    person(0, valence=0.35)
    line0 = capsys.readouterr().out.split()
    assert line0[:4] == ["0", "(human)", "0.350000", "forward"], line0
    state(1, ["agent1", "agent2"])
    agent2(1)
    state(2, ["agent2"])  # the person timed out at tick 1: nothing expressed
    line1 = capsys.readouterr().out.split()
    assert line1[:5] == ["1", "(human)", "-", "timed", "out"], line1
    assert table.rows[0]["agent1"] == {"fe": None, "valence": 0.35, "move": "forward"}


# --- the view: colours by preference, whole ticks, time courses, replay, trails, --view-port ------------


def record_inproc(tmp_path, scenario, condition, seed=0):
    """A recorded run (run.mcap and summary.json) of the services on the in-process bus; its directory."""
    import asyncio

    from services.runtime.inproc import run_inproc
    from services.runtime.node import RunSpec

    out = tmp_path / f"{scenario}-{condition}"
    assert asyncio.run(run_inproc(RunSpec(scenario, condition, seed, f"rec{seed}", out), quiet=True))[0] == 0
    return out


def recorded(out, suffix):
    """Every message of a recording whose key ends with ``suffix``, decoded as JSON."""
    from services.runtime.recorder import read_messages

    return [json.loads(data) for key, _, _, data in read_messages(out / "run.mcap") if key.endswith(suffix)]


def open_replay(page, out, http):
    view = start_view("--replay", str(out), "--http-port", str(http))
    open_page(page, f"http://127.0.0.1:{http}/")
    wait_js(page, "window.pcmView.frames > 0")
    return view


def scrub(page, index):
    page.evaluate(f"""() => {{ const s = document.getElementById('slider'); s.value = {index};
                              s.dispatchEvent(new Event('input')); }}""")


def rgb(hex_colour):
    return [int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)]


def test_view_colours_bodies_by_the_chosen_agents_preferences_with_a_legend(tmp_path):
    """Situation 2: the subject likes cube 2 (0.9) and dislikes cube 1 (0.3); the other likes cube 1.
    Colouring by name (cube1 green, cube2 red) would fail every pixel check here."""
    out = record_inproc(tmp_path, "situation2", "no_tom")
    diag = {(d["agent"], d["tick"]): d for d in recorded(out, "/diagnostics")}
    assert diag[("agent1", 20)]["prefs"][0] == [0.5, 0.5, 0.3, 0.9]  # no_tom: the subject's own q stays put
    pw, b = browser()
    view = None
    try:
        page = b.new_page(viewport={"width": 1500, "height": 1000})
        view = open_replay(page, out, free_port())
        scrub(page, 20)
        assert page.evaluate("window.pcmView.subject") == "agent1"
        green, red, grey = rgb("#22a05a"), rgb("#d03a2a"), rgb("#8a8a8a")
        drawn = page.evaluate("window.pcmView.drawn")
        assert pixel(page, "arena", *drawn["cube2"]["px"])[:3] == green
        assert pixel(page, "arena", *drawn["cube1"]["px"])[:3] == red
        legend = page.inner_text("#prefs")
        assert "cube2\t0.90\tagent1 likes a lot" in legend and "cube1\t0.30\tagent1 dislikes" in legend, legend
        # the other agent's eyes: it likes cube 1 and is neutral to cube 2
        page.select_option("#subject", "agent2")
        wait_js(page, "window.pcmView.subject === 'agent2'")
        assert pixel(page, "arena", *drawn["cube1"]["px"])[:3] == green
        assert pixel(page, "arena", *drawn["cube2"]["px"])[:3] == grey
        assert "cube1\t0.90\tagent2 likes a lot" in page.inner_text("#prefs")
        # its field of consciousness, coloured the same way
        wait_js(page, "window.pcmView.field && window.pcmView.field.agent === 'agent2' && window.pcmView.field.tick === 20")
        field = page.evaluate("window.pcmView.field")
        assert field["faces"] > 0 and field["colours"].get("cube1") == "#22a05a", field
    finally:
        b.close()
        pw.stop()
        if view is not None:
            view.terminate()
            view.wait(30)


def test_view_time_courses_have_axes_and_a_cursor_replay_plays_and_trails_break_at_teleports(tmp_path):
    out = record_inproc(tmp_path, "situation4", "fb")
    states = {s["tick"]: s for s in recorded(out, "/world/state") if not s["done"]}
    assert "swap" in states[30]["events"] and "reset" in states[28]["events"]
    # the agent the reset at 28 moves furthest
    jump = {a: math.dist(states[27]["poses"][a][:2], states[28]["poses"][a][:2]) for a in ("agent1", "agent2")}
    agent = max(jump, key=jump.get)
    assert jump[agent] > 0.1, jump
    pw, b = browser()
    view = None
    try:
        page = b.new_page(viewport={"width": 1500, "height": 1000})
        view = open_replay(page, out, free_port())
        wait_js(page, "window.pcmView.frames === 70")
        assert page.evaluate("window.pcmView.tick") == 0  # a replay opens at its first tick
        # play, pause, step
        page.click("#play")
        wait_js(page, "window.pcmView.tick >= 4")
        page.click("#play")
        assert page.evaluate("window.pcmView.playing") is False
        paused = page.evaluate("window.pcmView.tick")
        page.click("#fwd")
        assert page.evaluate("window.pcmView.tick") == paused + 1
        page.click("#back")
        page.click("#back")
        assert page.evaluate("window.pcmView.tick") == paused - 1
        # the plots: a tick axis, units, the events, and a cursor at the shown tick that scrubbing moves
        scrub(page, 10)
        fe10 = page.evaluate("window.pcmView.plots.fe")
        assert fe10["cursorTick"] == 10 and fe10["title"] == "free energy (nats)"
        assert fe10["xTicks"][:3] == [0, 10, 20] and 28 in fe10["events"] and 30 in fe10["events"]
        mid = fe10["top"] + fe10["height"] // 2
        assert pixel(page, "fe", fe10["cursorX"] - 1, mid)[:3] == rgb("#e0a000")
        scrub(page, 50)
        fe50 = page.evaluate("window.pcmView.plots.fe")
        assert fe50["cursorX"] > fe10["cursorX"] and (fe50["lo"], fe50["hi"]) == (fe10["lo"], fe10["hi"])  # no rescale
        assert pixel(page, "fe", fe50["cursorX"] - 1, mid)[:3] == rgb("#e0a000")
        assert pixel(page, "fe", fe10["cursorX"] - 1, mid)[:3] != rgb("#e0a000")
        assert page.evaluate("window.pcmView.plots.val")["title"].startswith("valence")
        fe = [d["fe"] for d in recorded(out, "/diagnostics")]
        assert fe50["lo"] <= min(fe) and max(fe) <= fe50["hi"]
        # trails break where the scene teleported the agent (the resets at 28 and 30), nowhere else
        scrub(page, 35)
        trails = page.evaluate("window.pcmView.trails")
        assert trails[agent] == [list(range(0, 28)), [28, 29], list(range(30, 36))], trails[agent]
        p27, p28 = states[27]["poses"][agent], states[28]["poses"][agent]
        x, y = page.evaluate(f"window.pcmView.px({(p27[0] + p28[0]) / 2}, {(p27[1] + p28[1]) / 2})")
        trail = page.evaluate(f"window.pcmView.trailColours['{agent}']")
        assert pixel(page, "arena", x, y)[:3] != trail
        # and a segment it did walk is drawn, in that colour, where no body lies on it
        drawn = page.evaluate("window.pcmView.drawn")
        walked = []
        for t in range(3, 27):
            a0, a1 = states[t]["poses"][agent], states[t + 1]["poses"][agent]
            px = page.evaluate(f"window.pcmView.px({(a0[0] + a1[0]) / 2}, {(a0[1] + a1[1]) / 2})")
            if math.dist(a0[:2], a1[:2]) > 0.03 and all(math.dist(px, d["px"]) > 90 for d in drawn.values()):
                walked.append(px)
        assert walked and pixel(page, "arena", *walked[0])[:3] == trail
    finally:
        b.close()
        pw.stop()
        if view is not None:
            view.terminate()
            view.wait(30)


def behind_centre(page, pose, metres=0.025):
    """The arena pixel ``metres`` behind an agent's centre (inside its body, off its heading line)."""
    x, y, th = pose
    return page.evaluate(f"window.pcmView.px({x - metres * math.cos(th)}, {y - metres * math.sin(th)})")


def page_rgb(page, expr):
    text = page.evaluate(expr)
    return [int(v) for v in text[text.index("(") + 1:text.index(")")].split(",")]


def test_live_view_draws_a_tick_once_whole_and_says_in_words_what_is_missing(tmp_path):
    """A person plays agent1: at tick 3 the world waits for its move, while agent2 has decided.  The
    view keeps drawing tick 2 (whole), says tick 3 waits for agent1, and draws tick 3 once it is whole."""
    port, http, vport = free_port(), free_port(), free_port()
    router = open_router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    watch = BusWatch(endpoint, "whole")
    view = start_view("situation1", "--connect", endpoint, "--run-id", "whole", "--http-port", str(vport))
    run = start_run(tmp_path, endpoint, "whole", "--human", "agent1", "--http-port", str(http), "--deadline", "120")
    pw = b = None
    try:
        pw, b = browser()
        human = b.new_page(viewport={"width": 1200, "height": 900})
        open_page(human, f"http://127.0.0.1:{http}/")
        wait_tick(human, watch, 3)
        watch.wait(lambda: ("agent2", 3) in watch.diag)
        vp = b.new_page(viewport={"width": 1500, "height": 1000})
        open_page(vp, f"http://127.0.0.1:{vport}/")
        wait_js(vp, "window.pcmView.frames === 4")
        wait_js(vp, "window.pcmView.statusText.includes('agent1: no valence or move yet')")
        assert vp.evaluate("window.pcmView.tick") == 2 and vp.evaluate("window.pcmView.whole") is True
        assert "Tick 3 is arriving (agent1: no valence or move yet)" in vp.inner_text("#status")
        # scrubbed to the partial tick, it says so in words and draws agent1 as not arrived
        scrub(vp, 3)
        assert vp.inner_text("#status") == "Tick 3 is partial — agent1: no valence or move yet"
        drawn = vp.evaluate("window.pcmView.drawn")
        assert drawn["agent1"]["valence"] is None and drawn["agent1"]["label"] == "agent1 (move not in yet)"
        assert drawn["agent2"]["move"] == watch.diag[("agent2", 3)].move
        assert pixel(vp, "arena", *behind_centre(vp, watch.states[3].poses["agent1"]))[:3] == [255, 255, 255]
        # the person speaks and moves: tick 3 is whole, drawn with what agent1 expressed and did
        human.keyboard.press("+")
        wait_js(human, "Math.abs(window.pcmHuman.state.valence - 0.1) < 1e-9")
        human.keyboard.press("ArrowUp")
        vp.check("#follow")
        wait_js(vp, "window.pcmView.tick === 3")
        drawn = vp.evaluate("window.pcmView.drawn")
        assert drawn["agent1"]["valence"] == pytest.approx(0.1) and drawn["agent1"]["label"] == "agent1 forward"
        assert pixel(vp, "arena", *behind_centre(vp, watch.states[3].poses["agent1"]))[:3] == \
            page_rgb(vp, "valenceColour(0.1)")
        assert page_rgb(vp, "valenceColour(0)") == [212, 212, 212]  # zero valence is neutral grey
        check_drawn(vp, watch.states[3].poses)
    finally:
        if b is not None:
            b.close()
            pw.stop()
        for p in (run, view):
            p.terminate()
            p.wait(30)
        watch.close()
        router.close()


class Lines:
    """The lines a process prints, read on a thread as they come."""

    def __init__(self, stream):
        import threading

        self.lines: list[str] = []
        self.thread = threading.Thread(target=lambda: [self.lines.append(x) for x in stream], daemon=True)
        self.thread.start()

    def wait(self, predicate, timeout=120.0):
        end = time.monotonic() + timeout
        while not any(predicate(x) for x in self.lines):
            assert time.monotonic() < end, f"no such line in {self.lines}"
            time.sleep(0.05)
        return next(x for x in self.lines if predicate(x))


def test_pcm_run_serves_the_live_view_of_that_very_run_on_view_port(tmp_path):
    vport = free_port()
    run = subprocess.Popen([sys.executable, "-m", "services.cli", "run", str(short_situation1(tmp_path, 30)),
                            "--condition", "dp1", "--view-port", str(vport), "--clock", "realtime", "--period", "0.2",
                            "--out", str(tmp_path / "run")], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True)
    out = Lines(run.stdout)
    pw = b = None
    try:
        line = out.wait(lambda x: x.startswith("# view: open"))
        assert line.strip() == f"# view: open http://127.0.0.1:{vport}/ (the live view of this run)"
        pw, b = browser()
        page = b.new_page(viewport={"width": 1500, "height": 1000})
        open_page(page, f"http://127.0.0.1:{vport}/")
        wait_js(page, "window.pcmView.frames >= 5", timeout=120000)
        assert page.inner_text("#run").endswith("(this run)")
        tick, drawn = page.evaluate("[window.pcmView.tick, window.pcmView.drawn]")
        # after the run: the page says so, with the command that replays it, and did not try to reconnect
        wait_js(page, "document.getElementById('status').textContent.startsWith('Run finished')", timeout=120000)
        assert f"pcm view --replay {tmp_path / 'run'}" in page.inner_text("#status")
        assert run.wait(60) in (0, 1)  # real time: a tick whose move came after its period is not completed
        rows = json.loads((tmp_path / "run" / "trajectory.json").read_text())
        truth = next(r for r in rows if r["tick"] == tick)["entities"]
        assert set(drawn) == set(truth)
        for name, d in drawn.items():
            assert d["world"] == pytest.approx(truth[name], abs=1e-12), name
    finally:
        if b is not None:
            b.close()
            pw.stop()
        if run.poll() is None:
            run.terminate()
            run.wait(30)


def test_a_busy_view_port_fails_the_run_at_start_with_one_line(tmp_path):
    import socket

    port = free_port()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", port))
        busy.listen()
        r = subprocess.run([sys.executable, "-m", "services.cli", "run", "situation1", "--view-port", str(port),
                            "--out", str(tmp_path / "run")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"error: --view-port {port}: 127.0.0.1:{port} is already in use"
    assert not (tmp_path / "run" / "summary.json").exists() and not (tmp_path / "run" / "run.mcap").exists()


def test_view_draws_a_chosen_agents_imagined_path_predictions_and_false_beliefs_where_the_recording_puts_them(
        tmp_path):
    """Situation 4 'fb': after the swap (tick 30) the other did not see it; the subject's own world has
    the cubes' new places, the world it attributes to the other their old ones."""
    out = record_inproc(tmp_path, "situation4", "fb")
    minds = {(m["agent"], m["tick"]): m for m in recorded(out, "/mind")}
    states = {s["tick"]: s for s in recorded(out, "/world/state") if not s["done"]}
    tick = 33
    m = minds[("agent1", tick)]
    assert m["planned"] and len(m["path"]) == m["dp"] == 3
    pw, b = browser()
    view = None
    try:
        page = b.new_page(viewport={"width": 1500, "height": 1150})
        view = open_replay(page, out, free_port())
        wait_js(page, "window.pcmView.frames === 70")
        scrub(page, tick)
        wait_js(page, f"window.pcmView.mind.agent === 'agent1' && window.pcmView.mind.tick === {tick} "
                      "&& window.pcmView.mind.drawn")
        ghosts = page.evaluate("window.pcmView.ghosts")
        assert [g["step"] for g in ghosts] == [1, 2, 3] and [g["move"] for g in ghosts] == [s["move"] for s in m["path"]]
        blue = rgb(page.evaluate("window.pcmView.ghostColours.agent1"))  # drawn by nothing else
        assert blue != rgb(page.evaluate("window.pcmView.colours.agent1"))
        for g, step in zip(ghosts, m["path"]):
            assert g["world"] == pytest.approx(step["poses"]["agent1"], abs=1e-12)
            assert list(g["px"]) == pytest.approx(page.evaluate(f"window.pcmView.px({g['world'][0]}, {g['world'][1]})"))
            assert pixel(page, "arena", *g["px"])[:3] == blue, g  # a ghost disc, where the recording puts it
        # the other's path as the subject predicts it
        predicted = page.evaluate("window.pcmView.predicted")
        assert len(predicted) == 3
        for p, step in zip(predicted, m["path"]):
            assert p["world"] == pytest.approx(step["poses"]["agent2"], abs=1e-12)
        assert pixel(page, "arena", *predicted[0]["px"])[:3] == rgb(page.evaluate("window.pcmView.ghostColours.agent2"))
        # the false belief it attributes: the other thinks cube 2 is where cube 2 was before the swap
        beliefs = {(bl.get("about"), bl["of"]): bl for bl in page.evaluate("window.pcmView.beliefs")}
        attributed = beliefs[("agent2", "cube2")]
        assert attributed["world"] == pytest.approx(m["attributed"]["agent2"]["cube2"], abs=1e-12)
        assert attributed["false_belief"] is True
        assert attributed["world"][:2] == pytest.approx(states[29]["poses"]["cube2"][:2], abs=1e-9)
        assert m["own"]["cube2"][:2] == pytest.approx(states[tick]["poses"]["cube2"][:2], abs=1e-9)
        assert ("agent2", "cube1") in beliefs and (None, "cube2") not in beliefs  # its own belief is right
        # the choice and its margin, and its field of consciousness
        assert page.inner_text("#margin") == f"{m['margin']:.4f}"
        assert f"Chose {m['chosen']}" in page.inner_text("#mind-text")
        wait_js(page, f"window.pcmView.field && window.pcmView.field.agent === 'agent1' && window.pcmView.field.tick === {tick}")
        assert page.evaluate("window.pcmView.field.faces") > 0
        page.screenshot(path=str(tmp_path / "view-mind.png"))
        keep_screenshot(tmp_path / "view-mind.png")
        # any agent: the other's own imagined path (dp 1)
        page.select_option("#subject", "agent2")
        wait_js(page, "window.pcmView.mind.agent === 'agent2' && window.pcmView.mind.drawn")
        ghosts = page.evaluate("window.pcmView.ghosts")
        assert len(ghosts) == len(minds[("agent2", tick)]["path"]) >= 1
        for g, step in zip(ghosts, minds[("agent2", tick)]["path"]):
            assert g["world"] == pytest.approx(step["poses"]["agent2"], abs=1e-12)
        orange = rgb(page.evaluate("window.pcmView.ghostColours.agent2"))
        assert all(pixel(page, "arena", *g["px"])[:3] == orange for g in ghosts)
        wait_js(page, f"window.pcmView.field && window.pcmView.field.agent === 'agent2' && window.pcmView.field.tick === {tick}")
    finally:
        b.close()
        pw.stop()
        if view is not None:
            view.terminate()
            view.wait(30)
