"""From a trajectory to speeds: signed speed along the forward axis by regression, with its standard error.

The regression slope of the along-axis position against time is the mean signed speed over the window. Its
standard error is a Newey-West (HAC) error, which holds for correlated residuals, combined with the tracker's
bias floor (a position bias that varies with the dot's sub-pixel phase turns into a slope error when the dot
moves less than a few pixels) and the calibration's relative uncertainty. The paper's measure (mean of distance
over time between consecutive frames) is given alongside: it is unsigned and biased upward by tracking
noise, which is why it is not the primary figure. Inputs may contain NaN for lost frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel

AXIS_ANGLES_DEG = {"+x": 0.0, "+y": 90.0, "-x": 180.0, "-y": 270.0}

Direction = Literal["forward", "backward", "stationary"]


def axis_angle_deg(forward: str | float) -> float | None:
    """Angle of a named axis or a number of degrees; None for "auto" (to be estimated)."""
    if isinstance(forward, str):
        if forward == "auto":
            return None
        return AXIS_ANGLES_DEG[forward]
    return float(forward) % 360.0


def unit_vector(angle_deg: float) -> tuple[float, float]:
    """Unit vector at `angle_deg` (x right, y down: +90 degrees points down the image)."""
    a = math.radians(angle_deg)
    return math.cos(a), math.sin(a)


def along_axis(x: np.ndarray, y: np.ndarray, angle_deg: float) -> np.ndarray:
    """Signed position along the axis at `angle_deg`."""
    ux, uy = unit_vector(angle_deg)
    return np.asarray(x, dtype=float) * ux + np.asarray(y, dtype=float) * uy


@dataclass(frozen=True)
class SpeedFit:
    """Slope of position against time with its standard error over `n` points."""

    speed: float
    se: float
    n: int
    residual_sd: float
    lag1_autocorrelation: float


def regression_speed(t: np.ndarray, s: np.ndarray) -> SpeedFit | None:
    """Least-squares slope of s(t) over the finite points; None with fewer than 3.

    SE is the larger of two corrections for correlated residuals: the OLS error times sqrt((1 + r) / (1 - r))
    for a lag-1 autocorrelation r > 0, and the Newey-West (Bartlett kernel) error, whose bandwidth is twice
    the lag at which the residuals' autocorrelation first falls to zero (at least the usual 4 (n/100)^(2/9)),
    which catches residuals that wander over many frames.
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(s, dtype=float)
    keep = np.isfinite(t) & np.isfinite(s)
    t, s = t[keep], s[keep]
    n = len(t)
    if n < 3:
        return None
    tc = t - t.mean()
    sxx = float(np.dot(tc, tc))
    if sxx <= 0:
        return None
    slope = float(np.dot(tc, s - s.mean()) / sxx)
    residual = s - s.mean() - slope * tc
    sd = math.sqrt(float(np.dot(residual, residual)) / (n - 2))
    lag1 = 0.0
    denominator = float(np.dot(residual, residual))
    if n > 3 and denominator > 0:
        lag1 = float(np.clip(np.dot(residual[1:], residual[:-1]) / denominator, -0.9, 0.9))
    ar1 = sd / math.sqrt(sxx) * (math.sqrt((1 + lag1) / (1 - lag1)) if lag1 > 0 else 1.0)
    return SpeedFit(slope, max(ar1, _newey_west_se(tc, residual, sxx)), n, sd, lag1)


def _newey_west_se(tc: np.ndarray, residual: np.ndarray, sxx: float) -> float:
    """HAC standard error of the slope for centred times `tc` and OLS residuals (Bartlett weights)."""
    n = len(tc)
    denominator = float(np.dot(residual, residual))
    if n < 4 or denominator <= 0:
        return 0.0
    rule = int(math.ceil(4 * (n / 100.0) ** (2 / 9)))
    crossing = 1
    while crossing < n // 2 and float(np.dot(residual[crossing:], residual[:-crossing])) > 0:
        crossing += 1
    bandwidth = min(max(rule, 2 * crossing), n // 3)
    score = tc * residual
    variance = float(np.dot(score, score))
    for lag in range(1, bandwidth + 1):
        variance += 2.0 * (1.0 - lag / (bandwidth + 1.0)) * float(np.dot(score[lag:], score[:-lag]))
    return math.sqrt(max(variance, 0.0) * n / (n - 2)) / sxx


def consecutive_steps(frame: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Distances and time steps between frames that follow each other directly and are both found."""
    frame = np.asarray(frame)
    x, y, t = (np.asarray(a, dtype=float) for a in (x, y, t))
    pair = (np.diff(frame) == 1) & np.isfinite(x[1:]) & np.isfinite(x[:-1]) & np.isfinite(y[1:]) & np.isfinite(y[:-1])
    distance = np.hypot(np.diff(x), np.diff(y))[pair]
    dt = np.diff(t)[pair]
    return distance, dt


def paper_speed(frame: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> float | None:
    """The paper's measure: mean over consecutive frame pairs of distance travelled / time between frames."""
    distance, dt = consecutive_steps(frame, t, x, y)
    good = dt > 0
    if not good.any():
        return None
    return float(np.mean(distance[good] / dt[good]))


def path_length(x: np.ndarray, y: np.ndarray) -> float:
    """Length of the polyline through the found positions (lost frames are skipped, gaps bridged)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    return float(np.sum(np.hypot(np.diff(x[keep]), np.diff(y[keep]))))


def signed_velocity(t: np.ndarray, s: np.ndarray, window_s: float = 0.1, order: int = 3) -> np.ndarray:
    """Savitzky-Golay derivative of s(t) per run of consecutive finite samples; NaN where a run is too short."""
    from scipy.signal import savgol_filter  # scipy.signal takes ~1 s to import; only pay it when used

    t, s = np.asarray(t, dtype=float), np.asarray(s, dtype=float)
    out = np.full(len(s), np.nan)
    finite = np.isfinite(s) & np.isfinite(t)
    start = 0
    while start < len(s):
        if not finite[start]:
            start += 1
            continue
        end = start
        while end < len(s) and finite[end]:
            end += 1
        run_t, run_s = t[start:end], s[start:end]
        if len(run_t) >= 2:
            dt = float(np.median(np.diff(run_t)))
            length = int(round(window_s / dt)) if dt > 0 else 0
            length = max(length | 1, order + 2 | 1)
            if len(run_s) >= length:
                out[start:end] = savgol_filter(run_s, length, order, deriv=1, delta=dt)
        start = end
    return out


def principal_axis_deg(x: np.ndarray, y: np.ndarray) -> float | None:
    """Axis (mod 180 degrees) along which the found positions spread most; None if fewer than 3 points."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3:
        return None
    xc, yc = x[keep] - x[keep].mean(), y[keep] - y[keep].mean()
    return math.degrees(0.5 * math.atan2(2 * float(np.dot(xc, yc)), float(np.dot(xc, xc) - np.dot(yc, yc)))) % 180.0


def orient_by_motion(axis_deg: float, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    """Pick the sense of an axis so the net motion along it is positive (a top view cannot tell front from back)."""
    fit = regression_speed(t, along_axis(x, y, axis_deg))
    if fit is not None and fit.speed < 0:
        return (axis_deg + 180.0) % 360.0
    return axis_deg % 360.0


class MotionSummary(BaseModel):
    """Speeds over the chosen window, in the trajectory's units (mm when calibrated).

    `speed_se` combines the parts given alongside in quadrature: `se_noise` (HAC regression error),
    `se_bias` (the tracker's bias floor over the distance travelled) and `se_calibration` (scale).
    """

    speed: float | None
    speed_se: float | None
    se_noise: float | None = None
    se_bias: float | None = None
    se_calibration: float | None = None
    paper_speed: float | None
    path_length: float | None
    direction: Direction | None
    points: int


def bias_se(bias_floor: float, period: float, duration: float, travel: float) -> float:
    """Speed error a position bias of up to `bias_floor` can cause over `duration`, moving `travel`.

    A bias that changes with the sub-pixel phase (period `period`) can shift the slope by about
    2 x bias / duration while the dot moves less than a period; over many periods it averages out
    (kept conservative: four periods count as one). Returned as a standard error (half of that shift).
    """
    if duration <= 0 or bias_floor <= 0:
        return 0.0
    periods = abs(travel) / (4.0 * period) if period > 0 else 0.0
    return bias_floor / duration / max(1.0, periods)


def summarize_motion(frame: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray, forward_deg: float,
                     window: tuple[float, float] | None = None, stationary: float = 0.0,
                     bias_floor: float = 0.0, bias_period: float = 1.0, scale_rel_se: float = 0.0
                     ) -> MotionSummary:
    """Signed speed along `forward_deg` by regression, the paper's measure and the path, over `window` (s).

    The SE combines the HAC error, the tracker's `bias_floor` (in the trajectory's units, repeating every
    `bias_period`, one pixel) and the relative calibration uncertainty `scale_rel_se`. Direction is
    stationary when |speed| <= max(`stationary` (the bench's resolution), 3 SE).
    """
    frame, t, x, y = np.asarray(frame), np.asarray(t, dtype=float), np.asarray(x, dtype=float), \
        np.asarray(y, dtype=float)
    if window is not None:
        inside = (t >= window[0]) & (t <= window[1])
        frame, t, x, y = frame[inside], t[inside], x[inside], y[inside]
    found = np.isfinite(x) & np.isfinite(y)
    along = along_axis(x, y, forward_deg)
    fit = regression_speed(t, along)
    direction: Direction | None = None
    se = se_b = se_c = None
    if fit is not None:
        keep = np.isfinite(along) & np.isfinite(t)
        duration = float(t[keep].max() - t[keep].min())
        se_b = bias_se(bias_floor, bias_period, duration, fit.speed * duration)
        se_c = abs(fit.speed) * scale_rel_se
        se = math.sqrt(fit.se ** 2 + se_b ** 2 + se_c ** 2)
        limit = max(stationary, 3.0 * se)
        direction = "forward" if fit.speed > limit else "backward" if fit.speed < -limit else "stationary"
    return MotionSummary(
        speed=fit.speed if fit else None,
        speed_se=se,
        se_noise=fit.se if fit else None,
        se_bias=se_b,
        se_calibration=se_c,
        paper_speed=paper_speed(frame, t, x, y),
        path_length=path_length(x, y) if found.sum() >= 2 else None,
        direction=direction,
        points=int(found.sum()),
    )
