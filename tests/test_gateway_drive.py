"""The gateway's motion core on a simulated Cozmo: drive, closed-loop moves, odometry between marker fixes."""

import math

import numpy as np
import pytest

from services.cozmo_gateway.controller import MoveController
from services.cozmo_gateway.fusion import PoseFusion, compose, inverse
from services.cozmo_gateway.geometry import CameraModel, Pose2D
from services.cozmo_gateway.localisation import Localiser
from services.cozmo_gateway.markers import MarkerMap
from services.cozmo_gateway.sim.camera import SimCamera
from services.cozmo_gateway.sim.drive import TRACK_M, SimulatedCozmo, integrate

CAMERA = CameraModel()
BOARD = MarkerMap.standing(0.04, [(0, 0.0, 0.045, 0.06, 0.0), (1, 0.0, -0.045, 0.06, 0.0)])


def test_differential_drive_arcs_are_exact():
    p = integrate(Pose2D(0, 0, 0), 0.1, 0.1)
    assert p == pytest.approx((0.1, 0.0, 0.0))
    q = integrate(Pose2D(0, 0, 0), -0.01, 0.01)
    assert q[:2] == pytest.approx((0.0, 0.0), abs=1e-12) and q.theta == pytest.approx(0.02 / TRACK_M)
    # a quarter circle of radius 0.1 m
    r = 0.1
    arc = integrate(Pose2D(0, 0, 0), (r - TRACK_M / 2) * math.pi / 2, (r + TRACK_M / 2) * math.pi / 2)
    assert arc == pytest.approx((r, r, math.pi / 2), abs=1e-12)


def test_pose_algebra_round_trips():
    a, b = Pose2D(0.3, -0.2, 1.1), Pose2D(-0.05, 0.4, -2.0)
    assert compose(a, compose(inverse(a), b)) == pytest.approx(tuple(b), abs=1e-12)


def robot_loop(robot, dt=0.02):
    return dict(drive=robot.drive_wheels, step=robot.step, dt=dt, lifted=lambda: robot.lifted)


@pytest.mark.parametrize("forward,turn", [(0.06, 0.0), (0.0, math.radians(40)), (0.0, math.radians(-40))])
def test_moves_reach_their_target_within_tolerance(forward, turn):
    robot = SimulatedCozmo(Pose2D(0.0, 0.0, 0.3), np.random.default_rng(1), slip_bias=(0, 0), slip_noise=0)
    ctl = MoveController()
    start = robot.pose
    out = ctl.execute(forward, turn, lambda: robot.pose, **robot_loop(robot))
    assert out.status == "done"
    end = robot.pose
    assert math.hypot(end.x - start.x, end.y - start.y) == pytest.approx(forward, abs=ctl.pos_tol_m + 1e-3)
    assert math.remainder(end.theta - start.theta - turn, 2 * math.pi) == pytest.approx(0, abs=ctl.ang_tol_rad)


def test_blocked_and_lifted_moves_fail_and_stop_the_wheels():
    robot = SimulatedCozmo(Pose2D(0, 0, 0), np.random.default_rng(2), blocked=True)
    out = MoveController().execute(0.06, 0.0, lambda: robot.pose, **robot_loop(robot))
    assert (out.status, out.reason) == ("failed", "blocked") and out.seconds < 2.0
    assert robot._wheels == (0.0, 0.0)
    robot = SimulatedCozmo(Pose2D(0, 0, 0), np.random.default_rng(2), lifted=True)
    assert MoveController().execute(0.06, 0.0, lambda: robot.pose, **robot_loop(robot)).reason == "lifted"


def error(est: Pose2D, true: Pose2D) -> float:
    """Position error plus the heading error's effect on a point 30 cm ahead (metres)."""
    return math.hypot(est.x - true.x, est.y - true.y) + 0.3 * abs(math.remainder(est.theta - true.theta, 2 * math.pi))


def test_marker_fixes_keep_the_pose_that_odometry_alone_loses():
    """Moves driven on the fused pose; real ArUco fixes on rendered frames after each move."""
    rng = np.random.default_rng(7)
    robot = SimulatedCozmo(Pose2D(0.34, 0.01, math.pi + 0.05), rng)
    loc, sim, ctl = Localiser(CAMERA, BOARD), SimCamera(CAMERA), MoveController()
    fused, dead = PoseFusion(), PoseFusion()
    first = loc.locate(sim.render(BOARD, robot.pose, 0.0, rng), 0.0)
    assert first is not None and fused.fix(first, robot.odometry) and dead.fix(first, robot.odometry)
    # look around, go away from the board and come back: long stretches without a fix
    plan = [(0.0, 0.35), (0.0, -0.7), (0.0, 0.35), (0.0, math.pi), (0.06, 0.0), (0.0, math.pi), (0.06, 0.0)] * 3
    errors, sigmas = [], []
    for fwd, turn in plan:
        before = fused.update(robot.odometry)
        out = ctl.execute(fwd, turn, lambda: fused.update(robot.odometry).pose, **robot_loop(robot))
        assert out.status == "done"
        during = fused.update(robot.odometry)
        assert during.source == "odometry" and during.position_sigma_m >= before.position_sigma_m
        fix = loc.locate(sim.render(BOARD, robot.pose, 0.0, rng), 0.0)
        if fix is not None and fused.fix(fix, robot.odometry):
            after = fused.update(robot.odometry)
            assert after.source == "markers"
            assert (after.position_sigma_m <= during.position_sigma_m or
                    after.heading_sigma_rad <= during.heading_sigma_rad)  # a fix never makes it worse in both
        f = fused.update(robot.odometry).pose
        errors.append(error(f, robot.pose))
        sigmas.append(fused.update(robot.odometry).position_sigma_m)
    dead_error = error(dead.update(robot.odometry).pose, robot.pose)
    print(f"error at 30 cm: fused median {np.median(errors) * 1e3:.1f} mm, max {max(errors) * 1e3:.1f} mm; "
          f"odometry alone: {dead_error * 1e3:.1f} mm")
    assert np.median(errors) < 0.01  # within 1 cm after the moves, mostly re-anchored
    assert dead_error > 3 * np.median(errors)  # odometry alone drifts
    fused.reset_odometry()
    assert fused.update(robot.odometry).source == "none"
