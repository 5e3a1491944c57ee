"""From a trajectory to speeds: signed speed along the forward axis by regression, with its standard error.

The regression slope of the along-axis position against time is the mean signed speed over the window; its
standard error is inflated for positively autocorrelated residuals. The paper's measure (mean of distance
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

    SE = residual SD / sqrt(sum (t - mean t)^2), times sqrt((1 + r) / (1 - r)) for a lag-1 residual
    autocorrelation r > 0 (fewer independent points than frames).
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
    inflation = math.sqrt((1 + lag1) / (1 - lag1)) if lag1 > 0 else 1.0
    return SpeedFit(slope, sd / math.sqrt(sxx) * inflation, n, sd, lag1)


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
    """Speeds over the chosen window, in the trajectory's units (mm when calibrated)."""

    speed: float | None
    speed_se: float | None
    paper_speed: float | None
    path_length: float | None
    direction: Direction | None
    points: int


def summarize_motion(frame: np.ndarray, t: np.ndarray, x: np.ndarray, y: np.ndarray, forward_deg: float,
                     window: tuple[float, float] | None = None, stationary: float = 0.5) -> MotionSummary:
    """Signed speed along `forward_deg` by regression, the paper's measure and the path, over `window` (s).

    Direction is stationary when |speed| <= max(`stationary`, 3 SE).
    """
    frame, t, x, y = np.asarray(frame), np.asarray(t, dtype=float), np.asarray(x, dtype=float), \
        np.asarray(y, dtype=float)
    if window is not None:
        inside = (t >= window[0]) & (t <= window[1])
        frame, t, x, y = frame[inside], t[inside], x[inside], y[inside]
    found = np.isfinite(x) & np.isfinite(y)
    fit = regression_speed(t, along_axis(x, y, forward_deg))
    direction: Direction | None = None
    if fit is not None:
        limit = max(stationary, 3.0 * fit.se)
        direction = "forward" if fit.speed > limit else "backward" if fit.speed < -limit else "stationary"
    return MotionSummary(
        speed=fit.speed if fit else None,
        speed_se=fit.se if fit else None,
        paper_speed=paper_speed(frame, t, x, y),
        path_length=path_length(x, y) if found.sum() >= 2 else None,
        direction=direction,
        points=int(found.sum()),
    )
