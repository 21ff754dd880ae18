"""The pcm command refuses bad input with the field and the problem named, and starts nothing."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parent.parent


def pcm(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=60)


def test_bad_scenario_file_names_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    text = (ROOT / "pcm_lib" / "scenarios" / "situation1.toml").read_text()
    bad.write_text(text.replace("prefs = [[0.5, 0.5, 0.75, 0.1]", "prefs = [[0.5, 0.5, 7.5, 0.1]"))
    r = pcm("run", str(bad), "--out", str(tmp_path / "run"))
    assert r.returncode == 2
    assert "agents.agent1.prefs[0][2]" in r.stderr and "outside [0.0, 1.0]" in r.stderr
    assert not (tmp_path / "run").exists()


def test_unknown_condition_and_bad_parameter_are_refused(tmp_path):
    r = pcm("run", "situation1", "--condition", "dp9", "--out", str(tmp_path / "a"))
    assert r.returncode == 2 and "unknown condition 'dp9'" in r.stderr and "dp1" in r.stderr
    r = pcm("run", "situation1", "--param", "fov_h_deg=500", "--out", str(tmp_path / "b"))
    assert r.returncode == 2 and "fov_h_deg" in r.stderr
    r = pcm("run", "situation1", "--param", "no_such_choice=1", "--out", str(tmp_path / "c"))
    assert r.returncode == 2 and "no_such_choice" in r.stderr
    r = pcm("run", "situation1", "--human", "cube1", "--out", str(tmp_path / "d"))
    assert r.returncode == 2 and "not an agent" in r.stderr


def test_direct_run_prints_every_iteration(tmp_path):
    r = pcm("run", "situation2", "--condition", "tom", "--transport", "direct", "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    rows = [line for line in r.stdout.splitlines() if line.strip() and line.split()[0].isdigit()]
    assert [int(line.split()[0]) for line in rows] == list(range(70))
    assert (tmp_path / "run" / "trajectory.json").exists()


def test_inspect_of_a_missing_recording(tmp_path):
    r = pcm("inspect", str(tmp_path / "none.mcap"))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_printable_markers_are_detected_with_their_ids(tmp_path):
    import cv2

    r = pcm("markers", "services/cozmo_gateway/marker_map.example.toml", "--out", str(tmp_path), "--dpi", "150")
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob("marker_*.png"))
    assert files
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        img = cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
        _, ids, _ = detector.detectMarkers(img)
        assert ids is not None and [int(i) for i in list(ids.ravel())] == [int(f.stem.split("_")[1])]
    bad = tmp_path / "bad.toml"
    bad.write_text('dictionary = "DICT_4X4_50"\n[[markers]]\nid = 0\nx = 0\ny = 0\nz = 0.06\nyaw_deg = 0\n')
    r = pcm("markers", str(bad), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "side_m" in r.stderr


# --- bad input: one line, exit 2, nothing started ------------------------------------------------------


def refused(r, *words):
    """Exit 2, a single line 'error: ...' naming the problem, and no run started (nothing on stdout)."""
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def scenario_with(tmp_path, old, new, name="bad.toml"):
    text = (ROOT / "pcm_lib" / "scenarios" / "situation1.toml").read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return str(path)


def test_non_finite_and_negative_scenario_numbers_are_refused_naming_the_field(tmp_path):
    cases = [
        ("x_m = [0.0, 0.0]", "x_m = [nan, 0.0]", "layout.0.x_m.0", "finite"),
        ("y_m = [0.0, 0.0]", "y_m = [0.0, inf]", "layout.0.y_m.1", "finite"),
        ("heading_deg = [-15.0, 15.0]", "heading_deg = [-inf, 15.0]", "layout.0.heading_deg.0", "finite"),
        ("distance_m = [0.14, 0.18]", "distance_m = [-0.14, 0.18]", "layout.1.distance_m.0", "greater than or equal to 0"),
        ("bearing_deg = [-10.0, 10.0]", "bearing_deg = [nan, 10.0]", "layout.1.bearing_deg.0", "finite"),
        ("iterations = 70", "iterations = 70\nmin_clearance_m = -0.5", "min_clearance_m", "greater than or equal to 0"),
        ("iterations = 70", "iterations = 70\nparams = { turn_deg = nan }", "params", "turn_deg: nan is not a finite"),
        ("p = 1.06e-68", 'p = 1.06e-68\n\n[[events]]\nat = 3\naction = "turn"\nentities = ["cube1"]\nangle_deg = inf',
         "events.0.angle_deg", "finite"),
        ("t = -23.19", "t = nan", "paper_effects.0.t", "finite"),
        ("[conditions.dp2.agents.agent1]\ndp = 2",
         "[conditions.dp2.agents.agent1]\ndp = 2\nprefs = [[0.5, 0.5, nan, 0.1], [0.5, 0.5, 0.5, 0.5]]",
         "conditions.dp2.agents.agent1.prefs[0][2]", "outside"),
    ]
    for i, (old, new, where, what) in enumerate(cases):
        bad = scenario_with(tmp_path, old, new, f"bad{i}.toml")
        refused(pcm("run", bad, "--out", str(tmp_path / f"run{i}")), where, what)
        assert not (tmp_path / f"run{i}").exists()


def test_bad_numbers_on_the_command_line_are_refused(tmp_path):
    out = tmp_path / "run"
    refused(pcm("run", "situation1", "--seed", "-1", "--out", str(out)), "--seed", "-1", ">= 0")
    refused(pcm("run", "situation1", "--seed", "x", "--out", str(out)), "--seed", "not an integer")
    refused(pcm("run", "situation1", "--deadline", "nan", "--out", str(out)), "--deadline", "finite")
    refused(pcm("run", "situation1", "--period", "-1", "--out", str(out)), "--period")
    for value in ("NaN", "Infinity", "-Infinity", "inf", "[1, NaN]"):
        refused(pcm("run", "situation1", "--param", f"turn_deg={value}", "--out", str(out)), "--param turn_deg",
                "not a finite number")
    refused(pcm("run", "situation1", "--param", "turn_deg", "--out", str(out)), "KEY=VALUE")
    refused(pcm("experiment", "situation1", "--seed", "-3", "--out", str(out)), "--seed")
    refused(pcm("experiment", "situation1", "--trials", "0", "--out", str(out)), "--trials")
    refused(pcm("experiment", "situation1", "--param", "turn_deg=nan", "--out", str(out)), "--param turn_deg")
    assert not out.exists()


def test_an_out_that_is_a_file_or_under_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep me")
    refused(pcm("run", "situation1", "--out", str(f)), str(f), "not a directory")
    refused(pcm("run", "situation1", "--out", str(f / "run")), str(f / "run"), "not a directory")
    refused(pcm("experiment", "situation1", "--out", str(f)), "not a directory")
    assert f.read_text() == "keep me"


def test_a_read_only_or_full_out_is_refused_before_anything_starts(tmp_path):
    from test_recording import fill, tiny_disk

    with tiny_disk(tmp_path / "disk", "256k") as disk:
        (disk / "old").mkdir()
        fill(disk / "filler")
        line = refused(pcm("run", "situation1", "--out", str(disk / "run")), str(disk / "run"),
                       "No space left on device")
        assert "cannot write there" in line
        refused(pcm("run", "situation1", "--out", str(disk / "old")), "No space left on device")
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "old"]  # nothing left behind
        assert list((disk / "old").iterdir()) == []
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        refused(pcm("run", "situation1", "--out", str(disk / "run")), "Read-only file system")
        refused(pcm("run", "situation1", "--out", str(disk / "old")), "Read-only file system")
