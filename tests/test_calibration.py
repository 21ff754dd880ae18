"""Camera calibration from a ChArUco board, end to end on rendered frames of a camera whose
intrinsics are known and are not the nominal ones (fx 5 % longer, principal point 10 and 8 px
off centre, barrel distortion), JPEG q50 like Cozmo's stream.

The frames come from ``SimCamera.render_sheet``, whose geometry (distortion included) is
itself checked first against OpenCV's projection and against the marker renderer, so the
calibration is compared with a truth that the renderer really drew.
"""

from __future__ import annotations

import argparse
import math
import struct
from dataclasses import replace

import cv2
import numpy as np
import pytest

from services.cozmo_gateway import calibration as C
from services.cozmo_gateway.geometry import CameraModel
from services.cozmo_gateway.localisation import Localiser
from services.cozmo_gateway.markers import MarkerMap, marker_image
from services.cozmo_gateway.sim.camera import SimCamera

NOMINAL = CameraModel()
TRUE = CameraModel(fx=NOMINAL.fx * 1.05, fy=NOMINAL.fx * 1.045, cx=170.0, cy=112.0, dist=(-0.05, 0.02, 0.0, 0.0, 0.0))
BOARD = C.DEFAULT_BOARD
DPI = 254  # 10 texels per mm: squares, markers and margin fall on whole texels
MARGIN_M = 0.01
N_VIEWS = 25


def board_sheet(board=BOARD):
    tex = C.board_image(board, dpi=DPI, margin_m=MARGIN_M)
    return tex, (tex.shape[1] / DPI * 0.0254, tex.shape[0] / DPI * 0.0254)


def random_view(rng, cam=TRUE, board=BOARD):
    """Sheet -> camera (R, t): a random point of the board at a random pixel, 15-40 cm away,
    tilted 10-45 degrees about a random axis and turned up to 30 degrees in its plane."""
    tilt, axis_angle = math.radians(rng.uniform(10, 45)), rng.uniform(0, 2 * math.pi)
    roll = math.radians(rng.uniform(-30, 30))
    R = cv2.Rodrigues(tilt * np.array([math.cos(axis_angle), math.sin(axis_angle), 0.0]))[0] \
        @ cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
    w, h = board.size_m
    anchor = np.array([MARGIN_M + rng.uniform(0.25, 0.75) * w, MARGIN_M + rng.uniform(0.25, 0.75) * h, 0.0])
    u, v, z = rng.uniform(0.2, 0.8) * cam.width, rng.uniform(0.2, 0.8) * cam.height, rng.uniform(0.15, 0.40)
    seen_at = np.array([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z])
    return R, seen_at - R @ anchor


@pytest.fixture(scope="module")
def views():
    tex, size = board_sheet()
    sim = SimCamera(TRUE)
    rng = np.random.default_rng(2024)
    poses = [random_view(rng) for _ in range(N_VIEWS)]
    return [sim.render_sheet(tex, size, R, t, rng, jpeg_quality=50) for R, t in poses], poses


@pytest.fixture(scope="module")
def result(views):
    return C.calibrate(views[0], BOARD)


# the renderer -----------------------------------------------------------------------------


def test_sheet_renderer_draws_corners_where_opencv_projects_them(views):
    """Distortion included: otherwise the calibration would be checked against a truth never drawn."""
    frames, poses = views
    obj = BOARD.cv_board().getChessboardCorners() + [MARGIN_M, MARGIN_M, 0.0]
    errors = []
    for frame, (R, t) in zip(frames[:8], poses[:8]):
        corners, ids = C.detect_board(frame, BOARD)
        proj, _ = cv2.projectPoints(obj[ids], cv2.Rodrigues(R)[0], t, TRUE.K, TRUE.dist_coeffs)
        errors.append(corners - proj.reshape(-1, 2))
    e = np.concatenate(errors)
    assert len(e) >= 8 * 6
    assert np.sqrt(np.mean(e**2)) < 0.3  # px, JPEG-50 corners (measured 0.1)
    assert np.all(np.abs(e.mean(axis=0)) < 0.1)  # no systematic shift


def test_sheet_renderer_matches_marker_renderer():
    """Two markers printed on one sheet, pinhole camera: the same corners as SimCamera.render draws."""
    side, ppm = 0.04, 8000
    marker_map = MarkerMap.standing(side, [(0, 0.0, 0.045, 0.06, 0.0), (1, 0.0, -0.045, 0.06, 0.0)])
    tex, size, to_world = two_marker_sheet(marker_map, ppm)
    sim = SimCamera(NOMINAL)
    loc = Localiser(NOMINAL, marker_map)
    rng = np.random.default_rng(3)
    diffs = []
    for _ in range(5):
        pose, head = (0.30 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), math.pi + rng.uniform(-0.2, 0.2)), 0.05
        a = loc.detect(sim.render(marker_map, pose, head, np.random.default_rng(1), noise_sigma=0.0, jpeg_quality=None))
        R, t = sheet_to_camera(NOMINAL, pose, head, to_world)
        b = loc.detect(sim.render_sheet(tex, size, R, t, np.random.default_rng(1), head_angle=head, noise_sigma=0.0,
                                        jpeg_quality=None))
        assert sorted(d.marker_id for d in a) == sorted(d.marker_id for d in b) == [0, 1]
        by_id = {d.marker_id: d.corners for d in b}
        diffs += [d.corners - by_id[d.marker_id] for d in a]
    assert np.max(np.abs(diffs)) < 0.25  # px


def two_marker_sheet(marker_map: MarkerMap, ppm: int):
    """A white sheet 18 x 8 cm holding the map's two standing markers (at x = 0, facing +X)."""
    w, h = 0.18, 0.08
    tex = np.full((int(h * ppm), int(w * ppm)), 255, np.uint8)
    right, down = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    origin = np.array([0.0, -w / 2, 0.06 + h / 2])  # the sheet's top-left corner seen from the front
    for mk in marker_map:
        side_px = int(round(mk.side_m * ppm))
        img = marker_image(marker_map.dictionary, mk.marker_id, side_px)
        x, y = (float(np.dot(mk.centre - origin, a)) for a in (right, down))
        c0, r0 = int(round((x - mk.side_m / 2) * ppm)), int(round((y - mk.side_m / 2) * ppm))
        tex[r0 : r0 + side_px, c0 : c0 + side_px] = img
    to_world = np.eye(4)
    to_world[:3, 0], to_world[:3, 1], to_world[:3, 2], to_world[:3, 3] = right, down, np.cross(right, down), origin
    return tex, (w, h), to_world


def sheet_to_camera(cam: CameraModel, pose, head, to_world):
    Rw, tw = cam.camera_pose(pose, head)
    return Rw @ to_world[:3, :3], Rw @ to_world[:3, 3] + tw


# calibration ------------------------------------------------------------------------------


def test_calibration_recovers_the_true_intrinsics(result):
    r = result
    print(f"\n{r.n_views} views: fx {r.fx:.2f} (true {TRUE.fx:.2f}, {100 * (r.fx / TRUE.fx - 1):+.2f} %), "
          f"fy {r.fy:.2f} (true {TRUE.fy:.2f}, {100 * (r.fy / TRUE.fy - 1):+.2f} %), "
          f"cx {r.cx:.2f} (true {TRUE.cx}), cy {r.cy:.2f} (true {TRUE.cy}), k1 {r.dist[0]:.4f} (true {TRUE.dist[0]}), "
          f"k2 {r.dist[1]:.4f} (true {TRUE.dist[1]}), RMS {r.rms_px:.3f} px")
    assert r.n_views >= N_VIEWS - 3 and (r.width, r.height) == (320, 240)
    # tolerances: 40 seeds of this set-up gave fx, fy within 0.7 % (sd 0.17 %), cx, cy within 1.9 px
    # (sd 0.65 and 0.5), k1 within 0.01; the nominal camera is 5 %, 10 px and 8 px off
    assert abs(r.fx / TRUE.fx - 1) < 0.01 and abs(r.fy / TRUE.fy - 1) < 0.01
    assert abs(r.cx - TRUE.cx) < 2.5 and abs(r.cy - TRUE.cy) < 2.5
    assert abs(r.dist[0] - TRUE.dist[0]) < 0.02
    assert r.dist[4] == 0.0  # k3 held at zero by DEFAULT_FLAGS
    # OpenCV's uncertainty is honest: the truth lies within 4 sigma (40 seeds: within 2.8)
    for est, true, sigma in zip((r.fx, r.fy, r.cx, r.cy), (TRUE.fx, TRUE.fy, TRUE.cx, TRUE.cy), r.sigma):
        assert abs(est - true) < 4 * sigma
    assert r.rms_px < 0.5  # sub-pixel (40 seeds: 0.08-0.16)
    assert len(r.per_view_px) == r.n_views and max(r.per_view_px) < 1.0


def test_per_view_errors_combine_to_the_rms(result, views):
    """RMS and per-view errors share one definition (Euclidean, per corner)."""
    counts = [len(C.detect_board(views[0][i], BOARD)[1]) for i in result.views]
    total = sum(e * e * n for e, n in zip(result.per_view_px, counts))
    assert math.sqrt(total / sum(counts)) == pytest.approx(result.rms_px, rel=1e-6)


def test_too_few_views_are_refused_clearly(views):
    frames = views[0]
    with pytest.raises(C.CalibrationError, match=r"too few usable views: 3 of 3 .*need 8"):
        C.calibrate(frames[:3], BOARD)
    blank = np.full((240, 320), 128, np.uint8)
    with pytest.raises(C.CalibrationError, match=r"0 of 10 .*frame 0: 0 board corners \(need 6\)"):
        C.calibrate([blank] * 10, BOARD)
    with pytest.raises(C.CalibrationError, match="frame 1: 640x480, but frame 0 is 320x240"):
        C.calibrate([frames[0], np.zeros((480, 640), np.uint8)], BOARD)
    with pytest.raises(C.CalibrationError, match="no frames"):
        C.calibrate([], BOARD)


def test_a_view_with_too_few_corners_is_skipped(views):
    """A frame that shows only a patch of the board (a few corners) is reported, not used."""
    frames = list(views[0][:10])
    corners, ids = C.detect_board(frames[0], BOARD)
    cx, cy = (int(v) for v in corners[np.argsort(ids)[len(ids) // 2]])
    for half in range(30, 90, 5):  # the smallest window around one corner that still shows some
        patch = np.full_like(frames[0], 128)
        window = (slice(max(0, cy - half), cy + half), slice(max(0, cx - half), cx + half))
        patch[window] = frames[0][window]
        n = len(C.detect_board(patch, BOARD)[1])
        if n:
            break
    assert 0 < n < C.MIN_CORNERS
    frames[0] = patch
    r = C.calibrate(frames, BOARD)
    assert 0 not in r.views and len(r.views) == 9
    assert r.skipped == ((0, f"{n} board corners (need {C.MIN_CORNERS})"),)


def test_an_arena_marker_with_a_board_id_is_named(views):
    """A second copy of a board marker in view makes the ChArUco detector drop the whole frame
    (measured; a copy of an id the frame does not show is harmless): the reason says so."""
    frames = list(views[0][:9])
    clutter = frames[0].copy()
    corners, _ = C.detect_board(clutter, BOARD)
    dictionary = BOARD.cv_board().getDictionary()
    _, seen, _ = cv2.aruco.ArucoDetector(dictionary).detectMarkers(clutter)
    twin = int(seen.min())
    # the twin, 24 px with its white margin, where the board is not
    free = [(y, x) for y in range(0, 240 - 36, 4) for x in range(0, 320 - 36, 4)
            if not np.any((corners[:, 0] > x - 20) & (corners[:, 0] < x + 56) & (corners[:, 1] > y - 20) & (corners[:, 1] < y + 56))]
    y, x = free[0]
    clutter[y : y + 36, x : x + 36] = marker_image(dictionary, twin, 24, 6)
    frames[0] = clutter
    r = C.calibrate(frames, BOARD)
    assert r.skipped == ((0, f"0 board corners (need 6); marker id(s) [{twin}] seen twice: "
                             "an arena marker with an id of the board in view?"),)
    assert C.calibrate(views[0][:9], BOARD).skipped == ()


def test_a_view_whose_corners_lie_on_one_line_is_skipped(views):
    """One column of corners (the board face on, masked to a strip): no constraint on the focal length."""
    sim, (tex, size) = SimCamera(TRUE), board_sheet()
    w, h = BOARD.size_m
    t = np.array([0.0, 0.0, 0.42]) - np.array([MARGIN_M + w / 2, MARGIN_M + h / 2, 0.0])
    face_on = sim.render_sheet(tex, size, np.eye(3), t, np.random.default_rng(0))
    corners, ids = C.detect_board(face_on, BOARD)
    x = int(corners[ids % (BOARD.squares_x - 1) == 1, 0].mean())
    for half in range(10, 40):  # wide enough for the markers either side, narrower than two squares
        strip = np.full_like(face_on, 128)
        strip[:, x - half : x + half] = face_on[:, x - half : x + half]
        ids = C.detect_board(strip, BOARD)[1]
        if len(ids) >= C.MIN_CORNERS:
            break
    assert len(ids) >= C.MIN_CORNERS and len(set(ids % (BOARD.squares_x - 1))) == 1  # one column
    r = C.calibrate([strip, *views[0][:8]], BOARD)
    assert r.skipped == ((0, "the corners seen lie on one line"),) and r.n_views == 8


# the calibration file ---------------------------------------------------------------------


def test_save_load_round_trip(result, tmp_path):
    path = C.save_calibration(tmp_path / "camera.toml", result)
    base = CameraModel(height_m=0.05, forward_m=0.025)
    cam = C.load_camera(path, base=base)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == \
        (result.width, result.height, result.fx, result.fy, result.cx, result.cy)
    assert cam.dist == result.dist and len(cam.dist) == 5
    assert (cam.height_m, cam.forward_m) == (0.05, 0.025)  # the mounting is not the file's business
    assert cam == result.camera(base)
    text = path.read_text()
    for key in ("rms_px", "views", "date", "[board]", "squares_x = 5", 'dictionary = "DICT_4X4_50"'):
        assert key in text
    assert C.load_camera(None) == NOMINAL  # no file: Cozmo's nominal intrinsics
    assert math.degrees(2 * math.atan(160 / NOMINAL.fx)) == pytest.approx(58.0)



def test_a_non_finite_value_is_refused_and_no_file_written(result, tmp_path):
    path = tmp_path / "camera.toml"
    with pytest.raises(C.CalibrationError, match="non-finite"):
        C.save_calibration(path, replace(result, fx=float("nan")))
    assert not path.exists()


GOOD = """width = 320
height = 240
fx = 303.0
fy = 302.0
cx = 170.0
cy = 112.0
dist = [-0.05, 0.02, 0.0, 0.0, 0.0]
rms_px = 0.14
views = 24
date = "2025-01-01T00:00:00+00:00"

[board]
squares_x = 5
squares_y = 7
square_m = 0.03
marker_m = 0.022
dictionary = "DICT_4X4_50"
"""


@pytest.mark.parametrize("old, new, field, problem", [
    ("fx = 303.0", "fx = -3.0", "fx", "positive"),
    ("fx = 303.0", "fx = 2.8", "fx", "millimetres"),
    ("fx = 303.0", 'fx = "303"', "fx", "finite number"),
    ("cy = 112.0\n", "", "cy", "missing"),
    ("cx = 170.0", "cx = 400.0", "cx", "outside the image"),
    ("width = 320", "width = 320.5", "width", "integer"),
    ("dist = [-0.05, 0.02, 0.0, 0.0, 0.0]", "dist = [-0.05, 0.02, 0.0]", "dist", "4, 5, 8, 12 or 14"),
    ("dist = [-0.05, 0.02, 0.0, 0.0, 0.0]", 'dist = [-0.05, "x", 0.0, 0.0]', "dist[1]", "finite number"),
    ("rms_px = 0.14", "rms_px = -1.0", "rms_px", "non-negative"),
    ("views = 24", "fov = 58", "fov", "unknown field"),
    ("squares_x = 5", "squares_x = 2", "board.squares_x", "at least 3"),
    ("marker_m = 0.022", "marker_m = 0.04", "board.marker_m", "smaller than its square"),
    ("marker_m = 0.022", "marker_m = 22", "board.marker_m", "millimetres"),
    ('dictionary = "DICT_4X4_50"', 'dictionary = "DICT_9X9"', "board.dictionary", "unknown ArUco dictionary"),
])
def test_bad_calibration_file_names_the_field(tmp_path, old, new, field, problem):
    assert old in GOOD
    path = tmp_path / "camera.toml"
    path.write_text(GOOD.replace(old, new))
    with pytest.raises(C.CalibrationFileError) as info:
        C.load_camera(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {field}:") and problem in msg


def test_good_file_loads_and_broken_or_missing_ones_are_explained(tmp_path):
    path = tmp_path / "camera.toml"
    path.write_text(GOOD)
    cam = C.load_camera(path)
    assert (cam.fx, cam.cy, cam.dist[0]) == (303.0, 112.0, -0.05)
    path.write_text("fx = = 3")
    with pytest.raises(C.CalibrationFileError, match="not valid TOML"):
        C.load_camera(path)
    with pytest.raises(C.CalibrationFileError, match=r"nope\.toml: no such calibration file"):
        C.load_camera(tmp_path / "nope.toml")


# the printed board ------------------------------------------------------------------------


def test_printed_board_png_is_detected(tmp_path):
    path = C.save_board_image(tmp_path / "board.png", BOARD, dpi=300)
    data = path.read_bytes()
    at = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[at + 4 : at + 13])
    assert unit == 1 and ppm_x == ppm_y and ppm_x * 0.0254 == pytest.approx(300, abs=0.01)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    px_per_m = 300 / 0.0254
    # 150 x 210 mm and 10 mm margins, to the pixel (each length is rounded to whole pixels)
    assert np.allclose(img.shape, (0.23 * px_per_m, 0.17 * px_per_m), atol=1.0)
    assert img.shape[1] / px_per_m <= 0.210 and img.shape[0] / px_per_m <= 0.297  # fits on A4
    # the whole page, scanned at a lower resolution (as a camera would see it face on)
    scale = 0.25
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    corners, ids = C.detect_board(small, BOARD)
    assert sorted(ids) == list(range((BOARD.squares_x - 1) * (BOARD.squares_y - 1)))
    expected = (BOARD.cv_board().getChessboardCorners()[ids, :2] + MARGIN_M) * px_per_m * scale - 0.5
    assert np.max(np.abs(corners - expected)) < 1.0  # px of the small image: the corners are where the board says


# the command ------------------------------------------------------------------------------


def parse(argv):
    parser = argparse.ArgumentParser(prog="pcm")
    C.add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_command_prints_the_board_and_calibrates_from_a_folder(tmp_path, views, capsys):
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    for i, f in enumerate(views[0]):
        cv2.imwrite(str(frames_dir / f"view_{i:02d}.{'png' if i % 2 else 'jpg'}"), f)
    (frames_dir / "notes.txt").write_text("not a frame")
    out, board_png = tmp_path / "camera.toml", tmp_path / "board.png"
    args = parse(["calibrate", "--images", str(frames_dir), "--out", str(out), "--board-out", str(board_png), "--dpi", "150"])
    assert args.func is C.run
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and "horizontal field of view" in printed and f"wrote {out}" in printed
    cam = C.load_camera(out)
    assert abs(cam.fx / TRUE.fx - 1) < 0.02
    assert cv2.imread(str(board_png)).shape[1] == round(0.17 * 150 / 0.0254)


def test_command_refuses_what_it_cannot_use(tmp_path, views, capsys):
    frames_dir = tmp_path / "few"
    frames_dir.mkdir()
    for i, f in enumerate(views[0][:3]):
        cv2.imwrite(str(frames_dir / f"{i}.png"), f)
    out = tmp_path / "camera.toml"
    assert C.run(parse(["calibrate", "--images", str(frames_dir), "--out", str(out)])) == 1
    assert "too few usable views" in capsys.readouterr().err and not out.exists()
    assert C.run(parse(["calibrate"])) == 2
    assert "nothing to do" in capsys.readouterr().err
    assert C.run(parse(["calibrate", "--images", str(tmp_path / "missing")])) == 2
    assert C.run(parse(["calibrate", "--board-out", str(tmp_path / "b.png"), "--marker-mm", "35"])) == 2
    assert "marker_m" in capsys.readouterr().err and not (tmp_path / "b.png").exists()


def test_an_out_that_cannot_be_written_is_one_line_and_exit_2_whatever_the_frames_came_from(tmp_path, views, capsys):
    """The frames of a robot's camera (``--robot``) and of a folder (``--images``) end in the same step."""
    from services.cozmo_gateway.calibration.command import calibrate_command

    (tmp_path / "a-file").write_text("")
    out = tmp_path / "a-file" / "camera.toml"
    args = parse(["calibrate", "--images", str(tmp_path), "--out", str(out)])
    names = [f"robot-{i:02d}" for i in range(len(views[0]))]
    assert calibrate_command(views[0], names, BOARD, args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {out}:") and not out.exists()


# what it is for ---------------------------------------------------------------------------


def test_calibrated_camera_localises_better_than_the_nominal_one(result):
    """Frames of the true camera (5 % longer, principal point off, distorted), two markers at 30 cm.

    With the nominal intrinsics the floor-constrained fit cannot explain the corners: the
    localiser refuses the frame (RMS over its 4 px limit) or lands centimetres off; with the
    calibrated ones it does about as well as with the truth.
    """
    marker_map = MarkerMap.standing(0.04, [(0, 0.0, 0.045, 0.06, 0.0), (1, 0.0, -0.045, 0.06, 0.0)])
    tex, size, to_world = two_marker_sheet(marker_map, 8000)
    sim = SimCamera(TRUE)
    cameras = {"nominal": NOMINAL, "calibrated": result.camera(), "true": TRUE}
    errors: dict[str, list[float]] = {k: [] for k in cameras}
    rng = np.random.default_rng(7)
    n = 12
    for _ in range(n):
        x, y = 0.30 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03)
        pose = (x, y, math.atan2(-y, -x) + math.radians(rng.uniform(-12, 12)))
        head = math.radians(rng.uniform(0, 8))
        frame = sim.render_sheet(tex, size, *sheet_to_camera(TRUE, pose, head, to_world), rng, head_angle=head)
        for k, cam in cameras.items():
            fix = Localiser(cam, marker_map).locate(frame, head)
            errors[k].append(math.inf if fix is None else math.hypot(fix.pose.x - pose[0], fix.pose.y - pose[1]))
    med = {k: float(np.median(v)) for k, v in errors.items()}
    nominal_ok = sum(e < 0.01 for e in errors["nominal"])
    print(f"\n{n} frames at 30 cm: calibrated median {med['calibrated'] * 1000:.1f} mm "
          f"(max {max(errors['calibrated']) * 1000:.1f}), true camera {med['true'] * 1000:.1f} mm; "
          f"nominal: {sum(math.isinf(e) for e in errors['nominal'])} refused, {nominal_ok} within 1 cm")
    assert all(math.isfinite(e) for e in errors["true"])  # both markers were in view
    assert all(e < 0.01 for e in errors["calibrated"])
    assert med["calibrated"] < 0.005 and med["calibrated"] < 2.0 * med["true"] + 0.001
    assert nominal_ok <= n // 4
