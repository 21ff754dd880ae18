"""The simulated Cozmo's hardware: its body (``drive.SimulatedCozmo``) and its camera, as the robot's protocol
and a test reach them.

The robot's thread advances the body in fixed physics steps, the protocol
drives its wheels and head and reads its sensors, a test reads the true pose
and changes the body (lifts it, blocks it): all under one lock.  The camera
renders the marker map from the true pose (or a test's own ``scene``).
"""

from __future__ import annotations

import threading

import numpy as np

from ..geometry import Pose2D
from ..markers import MarkerMap
from .camera import SimCamera
from .drive import SimulatedCozmo


class SimHardware:
    def __init__(self, marker_map: MarkerMap, pose: Pose2D, seed: int = 0, physics_hz: float = 200.0,
                 slip_bias: tuple[float, float] = (0.02, -0.015), scene=None):
        """``scene(pose, head_angle, rng) -> uint8 frame`` replaces the marker map's rendering."""
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC0]))
        self.body = SimulatedCozmo(pose=Pose2D(*pose), rng=rng, slip_bias=slip_bias, gyro=True)
        self.map = marker_map
        self.camera = SimCamera()
        self.scene = scene
        self._cam_rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA]))
        self.physics_dt = 1.0 / physics_hz
        self.lock = threading.Lock()  # body state, shared with a test
        self._stepped_to = 0.0

    def start(self, now: float) -> None:
        """The physics clock's zero (``time.monotonic``)."""
        self._stepped_to = now

    def advance(self, now: float) -> None:
        """The body stepped up to ``now`` in steps of ``physics_dt``."""
        with self.lock:
            while now - self._stepped_to >= self.physics_dt:
                self.body.step(self.physics_dt)
                self._stepped_to += self.physics_dt

    def true_pose(self) -> Pose2D:
        with self.lock:
            return self.body.pose

    def set(self, **state) -> None:
        """Change the body from a test: ``lifted=True``, ``blocked=True``, ``pose=Pose2D(...)``."""
        with self.lock:
            for k, v in state.items():
                setattr(self.body, k, v)

    def drive_wheels(self, left_mps: float, right_mps: float) -> None:
        with self.lock:
            self.body.drive_wheels(left_mps, right_mps)

    def set_head_angle(self, angle_rad: float) -> None:
        with self.lock:
            self.body.set_head_angle(angle_rad)

    def reset_odometry(self) -> None:
        with self.lock:
            self.body.reset_odometry()

    def sensors(self) -> tuple[Pose2D, float, bool, tuple[float, float]]:
        """What the robot reports of itself: (odometry, head angle, lifted, wheel speeds m/s)."""
        with self.lock:
            b = self.body
            return b.odometry, b.head_angle, b.lifted, b._wheels

    def frame(self) -> np.ndarray:
        """What the camera sees now (grey, uint8)."""
        with self.lock:
            pose, head = self.body.pose, self.body.head_angle
        if self.scene is not None:
            return self.scene(pose, head, self._cam_rng)
        return self.camera.render(self.map, pose, head, self._cam_rng, jpeg_quality=None)
