"""The robot's pose in the common frame: marker fixes, odometry in between.

A fix from the markers anchors the odometry frame in the world (the rigid
transform that maps the odometry pose at that instant onto the fix).  Between
fixes the published pose is the odometry carried through that anchor; its
uncertainty starts at the fix's and grows with the distance and the turning
done by dead reckoning.  When the odometry origin is reset (start, robot
lifted) the anchor is dropped until the next fix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .geometry import Pose2D
from .localisation import Fix


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """a o b: the pose b expressed in frame a."""
    c, s = math.cos(a.theta), math.sin(a.theta)
    return Pose2D(a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, a.theta + b.theta)


def inverse(a: Pose2D) -> Pose2D:
    c, s = math.cos(a.theta), math.sin(a.theta)
    return Pose2D(-(c * a.x + s * a.y), s * a.x - c * a.y, -a.theta)


@dataclass(frozen=True)
class FusedPose:
    pose: Pose2D
    source: str  # 'markers' | 'odometry' | 'none'
    position_sigma_m: float
    heading_sigma_rad: float


class PoseFusion:
    """Keeps world <- odometry; ``drift_per_m`` and ``drift_per_rad`` grow the uncertainty."""

    def __init__(self, drift_per_m: float = 0.05, drift_per_rad: float = 0.05, min_quality: str = "fair",
                 floor_m: float = 0.004, floor_rad: float = math.radians(0.3), independent_fixes: bool = False):
        self.floor_m, self.floor_rad = floor_m, floor_rad
        self.same_view_m, self.same_view_rad = 0.01, math.radians(5.0)
        # fixes from nearby viewpoints share their bias (the same markers at similar angles): by
        # default the uncertainty falls only to the better of estimate and fix, as covariance
        # intersection does for unknown correlations; True: a Kalman update across viewpoints
        self.independent_fixes = independent_fixes
        self.anchor: Pose2D | None = None  # world pose of the odometry origin
        self.base_sigma = (float("inf"), float("inf"))
        self.drift_per_m, self.drift_per_rad = drift_per_m, drift_per_rad
        self.accept = {"good"} | ({"fair"} if min_quality in ("fair", "weak") else set()) | (
            {"weak"} if min_quality == "weak" else set())
        self._since: Pose2D | None = None
        self._travel = (0.0, 0.0)

    def reset_odometry(self) -> None:
        self.anchor = None

    def fix(self, fix: Fix, odometry: Pose2D) -> bool:
        """Fold a fix taken at this odometry pose into the estimate; False if it is not trusted.

        Position and heading are each the inverse-variance blend of the
        dead-reckoned estimate and the fix (a Kalman update with a diagonal
        covariance): a far, uncertain fix barely moves a fresh estimate, a good
        one after a long drive takes over.  Fixes share much of their error (the
        same markers at similar angles: corner bias of small, far markers), so
        the pose is blended but the sigma only falls to the better of the two
        (``independent_fixes`` for a Kalman update), and never below the floor.
        """
        if fix.quality not in self.accept:
            return False
        pose, sp, sh = fix.pose, fix.position_sigma_m, fix.heading_sigma_rad
        if self.anchor is not None:
            now = self.update(odometry)
            ep, eh = now.position_sigma_m, now.heading_sigma_rad
            wp, wh = ep**2 / (ep**2 + sp**2), eh**2 / (eh**2 + sh**2)  # the fix's weights
            d_th = math.remainder(fix.pose.theta - now.pose.theta, 2 * math.pi)
            pose = Pose2D(now.pose.x + wp * (fix.pose.x - now.pose.x), now.pose.y + wp * (fix.pose.y - now.pose.y),
                          now.pose.theta + wh * d_th)
            same_view = self._travel[0] < self.same_view_m and self._travel[1] < self.same_view_rad
            if same_view or not self.independent_fixes:
                sp, sh = min(ep, sp), min(eh, sh)
            else:
                sp, sh = math.sqrt(1.0 / (1.0 / ep**2 + 1.0 / sp**2)), math.sqrt(1.0 / (1.0 / eh**2 + 1.0 / sh**2))
            sp, sh = max(self.floor_m, sp), max(self.floor_rad, sh)
        self.anchor = compose(pose, inverse(odometry))
        self.base_sigma = (sp, sh)
        self._since, self._travel = odometry, (0.0, 0.0)
        return True

    def update(self, odometry: Pose2D) -> FusedPose:
        if self.anchor is None:
            return FusedPose(odometry, "none", float("inf"), float("inf"))
        if self._since is not None:
            d = math.hypot(odometry.x - self._since.x, odometry.y - self._since.y)
            self._travel = (self._travel[0] + d, self._travel[1] + abs(odometry.theta - self._since.theta))
            self._since = odometry
        pose = compose(self.anchor, odometry)
        dist, turn = self._travel
        # 'markers' while dead reckoning has added nothing that matters (a gyro drifts even at rest)
        source = "markers" if dist < 1e-3 and turn < math.radians(0.5) else "odometry"
        return FusedPose(pose, source, self.base_sigma[0] + self.drift_per_m * dist + 0.02 * turn * dist,
                         self.base_sigma[1] + self.drift_per_rad * turn + 0.05 * dist)

    # the sigma added per metre and per radian of dead reckoning are deliberately generous: the
    # slip of Cozmo's treads is of a few percent (the simulated robot's default is 2 %)
