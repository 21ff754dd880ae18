"""How far to trust a floor fit: its pose's sigmas, whether a second minimum is nearly as good,
and a quality label.

Uncertainty: sigma_px^2 (J^T J)^-1 of the 3-DOF fit (so it grows with range, with fewer or
closer-together markers, and with the reprojection error), times ``inflation`` for what the
linearisation does not see (corner bias of the detector, JPEG blocks, mounting error), with
small floors.  A lone marker's sigmas get an extra ``single_inflation``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import OptimizeResult

from .floor_fit import wrap


@dataclass(frozen=True)
class Trust:
    """The trust in the best of a set of fits."""

    rms_px: float  # RMS per coordinate over all used corners
    position_sigma_m: float  # 1-sigma radius (sqrt of the trace of the x, y covariance)
    heading_sigma_rad: float
    ambiguous: bool  # a second, nearly as good solution exists
    quality: str  # 'good' | 'fair' | 'weak'


@dataclass(frozen=True)
class FixTrust:
    """The thresholds: the floor on the corner noise, the inflations, the ambiguity test and the
    largest RMS error the floor-plane model may leave."""

    sigma_floor_px: float
    inflation: float
    single_inflation: float
    ambiguity_chi2: float
    max_rms_px: float

    def assess(self, fits: list[OptimizeResult], n_markers: int) -> Trust | None:
        """The trust in ``fits[0]`` (fits sorted best first, of the corners of ``n_markers``
        markers), or None if the floor-plane model does not explain the corners."""
        best = fits[0]
        n_res = best.fun.size
        sse = 2.0 * best.cost
        rms = math.sqrt(sse / n_res)
        if rms > self.max_rms_px:
            return None  # the floor-plane model does not explain the corners (lifted, tilted, bad map)
        sigma_px = max(self.sigma_floor_px, math.sqrt(sse / max(n_res - 3, 1)))

        J = best.jac
        cov = sigma_px**2 * np.linalg.pinv(J.T @ J)
        # a lone marker's errors have heavy tails along the flat (yaw, lateral) direction
        inflation = self.inflation * (self.single_inflation if n_markers == 1 else 1.0)
        pos_sigma = inflation * math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))
        head_sigma = inflation * math.sqrt(max(cov[2, 2], 0.0))
        pos_sigma = max(pos_sigma, 0.002)
        head_sigma = max(head_sigma, math.radians(0.3))

        ambiguous = False
        for alt in fits[1:]:
            dtheta = abs(wrap(alt.x[2] - best.x[2]))
            dpos = float(np.hypot(*(alt.x[:2] - best.x[:2])))
            if dtheta < math.radians(0.5) and dpos < 0.005:
                continue  # the same minimum
            if 2.0 * (alt.cost - best.cost) / sigma_px**2 < self.ambiguity_chi2:
                ambiguous = True
                head_sigma = max(head_sigma, dtheta)
                pos_sigma = max(pos_sigma, dpos)
        return Trust(rms, pos_sigma, head_sigma, ambiguous, quality(n_markers, ambiguous, head_sigma, pos_sigma, rms))


def quality(n_markers: int, ambiguous: bool, head_sigma: float, pos_sigma: float, rms: float) -> str:
    """'good', 'fair' or 'weak': a lone marker or an ambiguous fit is always 'weak'."""
    if (
        n_markers >= 2
        and not ambiguous
        and head_sigma <= math.radians(2.0)
        and pos_sigma <= 0.015
        and rms <= 1.5
    ):
        return "good"
    if n_markers >= 2 and not ambiguous and head_sigma <= math.radians(5.0) and pos_sigma <= 0.04 and rms <= 2.0:
        return "fair"
    return "weak"
