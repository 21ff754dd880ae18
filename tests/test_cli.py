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
