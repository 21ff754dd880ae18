"""ArUco localisation end to end: rendered Cozmo frames (blur, noise, JPEG q50) -> real detection -> pose.

No mocks: every frame goes through cv2.aruco and solvePnP.  The renderer and the localiser
share the CameraModel, so these tests check detection, solving and the mounting algebra,
not whether the nominal intrinsics fit a particular robot.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from services.cozmo_gateway.geometry import CameraModel, Pose2D
from services.cozmo_gateway.localisation import Fix, Localiser
from services.cozmo_gateway.markers import MarkerMap, MarkerMapError, MarkerPose, standing_transform
from services.cozmo_gateway.sim.camera import SimCamera

EXAMPLE_TOML = Path(__file__).resolve().parents[1] / "services" / "cozmo_gateway" / "marker_map.example.toml"
SIDE = 0.04
BOARD_Z = 0.06

CAMERA = CameraModel()
SIM = SimCamera(CAMERA)


def board_map(extra=()) -> MarkerMap:
    """Two markers 9 cm apart on a vertical board at x = 0, facing +X."""
    return MarkerMap.standing(SIDE, [(0, 0.0, 0.045, BOARD_Z, 0.0), (1, 0.0, -0.045, BOARD_Z, 0.0), *extra])


def heading_error(a: float, b: float) -> float:
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def position_error(fix: Fix, pose) -> float:
    return math.hypot(fix.pose.x - pose[0], fix.pose.y - pose[1])


def all_in_view(marker_map: MarkerMap, pose, head: float, margin_px: float = 4.0) -> bool:
    """Every marker, white margin included, inside the frame: the detector misses a marker
    whose margin runs off the image edge (measured: cv2.aruco drops it)."""
    R, t = CAMERA.camera_pose(pose, head)
    for mk in marker_map:
        uv, z = CAMERA.project(mk.corners_world(margin_m=SIM.quiet_zone * mk.side_m), R, t)
        if np.any(z <= 0) or uv.min() < margin_px or np.any(uv[:, 0] > CAMERA.width - margin_px) \
                or np.any(uv[:, 1] > CAMERA.height - margin_px):
            return False
    return True


def test_camera_pose_round_trip():
    """robot_pose_from_camera inverts camera_pose, lens offset included."""
    model = CameraModel(lens_offset_m=0.012)
    pose, head = Pose2D(0.31, -0.07, 2.5), math.radians(20)
    R, t = model.camera_pose(pose, head)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    centre = -R.T @ t
    assert centre[2] == pytest.approx(model.height_m + 0.012 * math.sin(head))
    assert R[2, 2] == pytest.approx(math.sin(head))  # optical axis pitched up by the head angle
    back = model.robot_pose_from_camera(R, t, head)
    assert np.allclose(back, pose, atol=1e-12)


def test_two_markers_at_30cm_median_error():
    """The brief's accuracy target: two markers 9 cm apart at ~30 cm, JPEG q50 frames."""
    marker_map = board_map()
    loc = Localiser(CAMERA, marker_map)
    rng = np.random.default_rng(20210)
    pos_err, head_err, redrawn = [], [], 0
    while len(pos_err) < 40:
        x, y = 0.30 + rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02)
        aim = math.atan2(-y, -x)  # towards the board centre
        pose = (x, y, aim + math.radians(rng.uniform(-15, 15)))
        head = math.radians(rng.uniform(0, 10))
        if not all_in_view(marker_map, pose, head):
            redrawn += 1
            continue
        frame = SIM.render(marker_map, pose, head, rng, jpeg_quality=50)
        fix = loc.locate(frame, head)
        assert fix is not None
        assert sorted(fix.marker_ids) == [0, 1]
        pe, he = position_error(fix, pose), heading_error(fix.pose.theta, pose[2])
        # the reported sigmas are honest: the truth lies within 3 of them
        assert pe <= 3 * fix.position_sigma_m and he <= 3 * fix.heading_sigma_rad
        pos_err.append(pe)
        head_err.append(he)
    med_pos, med_head = float(np.median(pos_err)), math.degrees(float(np.median(head_err)))
    print(f"\ntwo markers at 30 cm, {len(pos_err)} poses ({redrawn} redrawn to keep both in view): "
          f"median position error {med_pos * 1000:.2f} mm (max {max(pos_err) * 1000:.2f}), "
          f"median heading error {med_head:.2f} deg (max {math.degrees(max(head_err)):.2f})")
    assert med_pos <= 0.010
    assert med_head <= 2.0


def test_single_face_on_marker_is_never_confidently_wrong():
    """One face-on marker at 30-50 cm: its heading is often degrees off, so it must not be trusted.

    Precisely: a fix is *confident* when its quality is 'good' or 'fair'; its heading is
    *wrong* when the actual heading error exceeds the reported heading_sigma_rad.  No fix may
    be both.  Beyond that, the localiser labels every lone-marker fix 'weak', and even a
    'weak' fix's sigma must cover the truth within 2 sigma (so a filter weighting by sigma is
    not misled either).
    """
    marker_map = MarkerMap.standing(SIDE, [(0, 0.0, 0.0, BOARD_Z, 0.0)])
    loc = Localiser(CAMERA, marker_map)
    rng = np.random.default_rng(7)
    errors, n_none, qualities = [], 0, []
    for _ in range(30):
        d = rng.uniform(0.30, 0.50)
        y = rng.uniform(-0.01, 0.01)
        pose = (d, y, math.pi + math.radians(rng.uniform(-5, 5)))  # facing the marker
        head = math.radians(rng.uniform(0, 10))
        fix = loc.locate(SIM.render(marker_map, pose, head, rng, jpeg_quality=50), head)
        if fix is None:
            n_none += 1
            continue
        he = heading_error(fix.pose.theta, pose[2])
        confident = fix.quality in ("good", "fair")
        assert not (confident and he > fix.heading_sigma_rad), (fix, he)
        assert fix.quality == "weak"  # the localiser's policy for a lone marker
        assert he <= 2 * fix.heading_sigma_rad, (math.degrees(he), math.degrees(fix.heading_sigma_rad))
        errors.append(he)
        qualities.append(fix.quality)
    print(f"\nsingle face-on marker at 30-50 cm: {n_none} None, qualities {sorted(set(qualities))}, "
          f"heading errors median {math.degrees(float(np.median(errors))):.1f} deg, "
          f"max {math.degrees(max(errors)):.1f} deg")
    # the hazard is real here: naively trusted, some of these headings would be degrees off
    assert max(errors) > math.radians(3)


def test_far_markers_are_rejected():
    rng = np.random.default_rng(3)
    pose, head = (2.0, 0.0, math.pi), 0.0

    small = MarkerMap.standing(SIDE, [(0, 0.0, 0.0, BOARD_Z, 0.0)])
    assert Localiser(CAMERA, small).locate(SIM.render(small, pose, head, rng), head) is None

    # a 15 cm marker at 2 m is detected (about 21 px) but is beyond the 1.2 m range
    big = MarkerMap.standing(0.15, [(0, 0.0, 0.0, 0.12, 0.0)])
    loc = Localiser(CAMERA, big)
    frame = SIM.render(big, pose, head, rng)
    assert [d.marker_id for d in loc.detect(frame)] == [0]
    assert loc.locate(frame, head) is None

    # next to a near board, the far marker is left out of the solution and reported as ignored
    mixed = MarkerMap([*board_map(), MarkerPose.standing(9, 0.15, -1.7, 0.30, 0.60, math.radians(-8))])
    loc = Localiser(CAMERA, mixed)
    pose, head = (0.30, 0.0, math.pi), math.radians(8)
    frame = SIM.render(mixed, pose, head, rng)
    assert 9 in [d.marker_id for d in loc.detect(frame)]
    fix = loc.locate(frame, head)
    assert fix is not None
    assert sorted(fix.marker_ids) == [0, 1] and fix.ignored_ids == (9,)
    assert position_error(fix, pose) < 0.01


def test_marker_cut_by_the_image_edge_is_not_used():
    """The detector still reports a marker whose corner lies just outside the frame, with that
    corner clamped to the edge; solving with it would bias the pose."""
    marker_map = board_map()
    loc = Localiser(CAMERA, marker_map)
    pose, head = (0.30, 0.0, math.pi + math.radians(15)), 0.05
    R, t = CAMERA.camera_pose(pose, head)
    assert CAMERA.project(marker_map.corners_world(0), R, t)[0][:, 0].max() > CAMERA.width - 0.5  # cut
    frame = SIM.render(marker_map, pose, head, np.random.default_rng(0))
    assert 0 in [d.marker_id for d in loc.detect(frame)]
    fix = loc.locate(frame, head)
    assert fix is not None and fix.marker_ids == (1,) and fix.ignored_ids == (0,)
    assert fix.quality == "weak"


def test_no_marker_gives_none():
    rng = np.random.default_rng(0)
    empty = MarkerMap([])
    frame = SIM.render(empty, (0.3, 0.0, math.pi), 0.0, rng)
    assert Localiser(CAMERA, board_map()).locate(frame, 0.0) is None


def test_unknown_marker_is_ignored():
    rng = np.random.default_rng(1)
    known = board_map()
    world = board_map(extra=[(7, 0.0, 0.0, 0.12, 0.0)])  # printed and in view, but not in the map
    loc = Localiser(CAMERA, known)
    pose, head = (0.32, 0.0, math.pi), math.radians(10)
    frame = SIM.render(world, pose, head, rng)
    assert 7 in [d.marker_id for d in loc.detect(frame)]
    fix = loc.locate(frame, head)
    assert fix is not None and sorted(fix.marker_ids) == [0, 1] and 7 not in fix.ignored_ids
    assert position_error(fix, pose) < 0.01

    only_unknown = MarkerMap.standing(SIDE, [(7, 0.0, 0.0, BOARD_Z, 0.0)])
    frame = SIM.render(only_unknown, pose, head, rng)
    assert loc.locate(frame, head) is None


def test_example_map_loads():
    m = MarkerMap.from_toml(EXAMPLE_TOML)
    assert m.dictionary_name == "DICT_4X4_50"
    assert set(m.ids) == {0, 1, 2, 3, 4, 5}
    assert m[4].side_m == pytest.approx(0.06)
    assert np.allclose(m.corners_world(0).mean(axis=0), [0.0, 0.045, 0.06])
    assert np.allclose(m[2].normal, [0.0, -1.0, 0.0], atol=1e-12)
    assert np.allclose(m[5].normal, [0.0, 0.0, 1.0])


GOOD = """
dictionary = "DICT_4X4_50"
side_m = 0.04
[[markers]]
id = 0
x = 0.0
y = 0.0
z = 0.06
yaw_deg = 0.0
"""


@pytest.mark.parametrize(
    "text, field",
    [
        (GOOD.replace("side_m = 0.04\n", ""), r"^side_m: missing"),
        (GOOD + "[[markers]]\nid = 0\nx = 1.0\ny = 0.0\nz = 0.06\nyaw_deg = 90.0\n", r"^markers\[1\]\.id: duplicate"),
        (GOOD.replace("yaw_deg = 0.0", 'yaw_deg = "north"'), r"^markers\[0\]\.yaw_deg"),
        (GOOD.replace("yaw_deg = 0.0", "yaw_deg = 720.0"), r"^markers\[0\]\.yaw_deg"),
        (GOOD.replace("yaw_deg = 0.0\n", ""), r"^markers\[0\]\.yaw_deg: missing"),
        (GOOD.replace("z = 0.06", "z = 0.06\nyaw = 0.0"), r"^markers\[0\]\.yaw: unknown"),
        (GOOD.replace("id = 0", "id = 50"), r"^markers\[0\]\.id: 50 is outside"),
        (GOOD.replace("side_m = 0.04", "side_m = 40"), r"^side_m"),
        (GOOD.replace("DICT_4X4_50", "DICT_4X4_51"), r"^dictionary"),
    ],
)
def test_marker_map_errors_name_the_field(tmp_path, text, field):
    path = tmp_path / "map.toml"
    path.write_text(text)
    with pytest.raises(MarkerMapError) as info:
        MarkerMap.from_toml(path)
    file, _, rest = str(info.value).partition(": ")  # the file, then the field and the problem
    assert file == str(path) and re.match(field, rest), str(info.value)


def test_a_missing_or_broken_marker_map_is_named_in_one_line(tmp_path):
    with pytest.raises(MarkerMapError, match=r"^\S*nope\.toml: no such marker map$"):
        MarkerMap.from_toml(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("side_m = = 1")
    with pytest.raises(MarkerMapError, match=r"bad\.toml: not valid TOML: "):
        MarkerMap.from_toml(tmp_path / "bad.toml")


def test_corner_order_matches_detector():
    """corners_world, projected, lands on the detector's corners in the detector's order.

    Includes a marker rotated 90 degrees in its own plane (generic transform), so a wrong
    order could not pass by symmetry.
    """
    roll = np.eye(4)
    roll[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about the face normal
    marker_map = MarkerMap([
        MarkerPose.standing(3, SIDE, 0.0, 0.05, BOARD_Z, math.radians(25)),
        MarkerPose(4, SIDE, standing_transform(0.0, -0.05, BOARD_Z, math.radians(-10)) @ roll),
    ])
    loc = Localiser(CAMERA, marker_map)
    rng = np.random.default_rng(5)
    pose, head = Pose2D(0.28, 0.02, math.pi - 0.1), math.radians(5)
    frame = SIM.render(marker_map, pose, head, rng, jpeg_quality=50)
    R, t = CAMERA.camera_pose(pose, head)
    detections = {d.marker_id: d.corners for d in loc.detect(frame)}
    assert set(detections) == {3, 4}
    for mid, corners in detections.items():
        projected, _ = CAMERA.project(marker_map.corners_world(mid), R, t)
        assert np.abs(corners - projected).max() < 1.0, (mid, corners, projected)
