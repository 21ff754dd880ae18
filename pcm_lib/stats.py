"""The paper's statistics (Appendix 'Data analysis'): end states and a GLM linear trend.

The end state of a trial is the mean of a metric over iterations 60-70.  Across
the ordered conditions of a situation, the paper's t-tests come from the
general linear model with the condition's rank as regressor (a linear trend:
df = 3 x 100 - 2 = 298 for three conditions of 100 trials; with two
conditions it is the two-sample t-test, df = 198).  The slope's t and p come
from scipy's ordinary least squares (``scipy.stats.linregress``).  Adjacent
conditions are also compared pairwise (two-sample t and Cohen's d), and our t
is set against the paper's as the ratio of magnitudes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

END_WINDOW = (60, 70)  # iterations, inclusive of 60, up to the last (69 when 0-based of 70)


def end_state(values: np.ndarray, iterations: np.ndarray, window: tuple[int, int] = END_WINDOW) -> float:
    """Mean of a metric over the end window of one trial (iterations are 0-based ticks)."""
    mask = (iterations >= window[0]) & (iterations <= window[1])
    if not mask.any():
        raise ValueError(f"no iteration inside the end window {window}")
    return float(np.mean(values[mask]))


@dataclass(frozen=True)
class Trend:
    t: float
    df: int
    p: float
    slope: float
    end_means: dict[str, float]
    n: dict[str, int]


def linear_trend(end_states: dict[str, np.ndarray], order: list[str]) -> Trend:
    """t-test of the slope of end states regressed on condition rank (0, 1, 2, ...)."""
    missing = [c for c in order if c not in end_states]
    if missing:
        raise ValueError(f"no end states for conditions {missing}")
    x = np.concatenate([np.full(len(end_states[c]), i, dtype=float) for i, c in enumerate(order)])
    y = np.concatenate([np.asarray(end_states[c], dtype=float) for c in order])
    if len(order) < 2 or len(y) < 3:
        raise ValueError("a trend needs at least two conditions and three trials")
    res = sps.linregress(x, y)
    t = float(res.slope / res.stderr) if res.stderr > 0 else (0.0 if res.slope == 0 else float(np.sign(res.slope)) * np.inf)
    return Trend(t=t, df=len(y) - 2, p=float(res.pvalue) if np.isfinite(res.pvalue) else 1.0, slope=float(res.slope),
                 end_means={c: float(np.mean(end_states[c])) for c in order},
                 n={c: int(len(end_states[c])) for c in order})


def mean_and_se(samples: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard error of the mean across trials."""
    samples = np.asarray(samples, dtype=float)
    n = samples.shape[axis]
    sd = samples.std(axis=axis, ddof=1) if n > 1 else np.zeros_like(samples.mean(axis=axis))
    return samples.mean(axis=axis), sd / np.sqrt(max(n, 1))


@dataclass(frozen=True)
class Contrast:
    """Two conditions compared: Student's two-sample t (pooled variance, as the GLM) and Cohen's d."""

    t: float
    df: int
    p: float
    d: float  # (mean_b - mean_a) / pooled standard deviation
    mean_a: float
    mean_b: float


def pairwise_contrast(a: np.ndarray, b: np.ndarray) -> Contrast:
    """Two-sample t-test of b against a (scipy.stats.ttest_ind) and Cohen's d with the pooled SD.

    The sign follows b - a, so an ordered pair (earlier, later condition) has
    the sign of the paper's linear trend when the effect runs the same way.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) < 2 or len(b) < 2:
        raise ValueError("a contrast needs at least two trials per condition")
    res = sps.ttest_ind(b, a)
    pooled = np.sqrt(((len(a) - 1) * a.var(ddof=1) + (len(b) - 1) * b.var(ddof=1)) / (len(a) + len(b) - 2))
    diff = float(b.mean() - a.mean())
    d = diff / pooled if pooled > 0 else (0.0 if diff == 0 else float(np.sign(diff)) * np.inf)
    t, p = float(res.statistic), float(res.pvalue)
    if not np.isfinite(t):  # both conditions constant
        t, p = (0.0, 1.0) if diff == 0 else (float(np.sign(diff)) * np.inf, 0.0)
    return Contrast(t=t, df=len(a) + len(b) - 2, p=p, d=float(d), mean_a=float(a.mean()), mean_b=float(b.mean()))


def t_ratio(ours: float, paper: float) -> float:
    """ours / paper |t|: 1 when the magnitudes agree (the sign is judged separately)."""
    return float(abs(ours) / abs(paper)) if paper else float("nan")
