"""Forward and backward peak of a speed curve, between grid points, with standard errors from the repeat scatter.

Method (docs/sweeps.md "Peak estimates"): the direction's extreme point is found among the points that are
significantly moving that way (`detect_regions`, so a peak here is a peak of the report's region). A curve is
fitted through it and its highest neighbours, 3 to `max_points` points on whatever grid the sweep used:
- "lorentzian": 1/v is a parabola in f for a Lorentzian resonance v = A / (1 + ((f - f0)/g)^2), so a weighted
  parabola through 1/v (weights v^4 / sem^2) has its vertex at f0 and 1/vertex as the peak speed. Used when
  every point of the window is clearly moving (|v| > `lorentz_min_snr` sem), as near a resonance peak.
- "parabola": a weighted parabola through v itself (weights 1 / sem^2), where the window holds weak points.
- "grid": the extreme point itself, when no concave fit puts its vertex inside the window (e.g. the peak sits at
  the end of the range); its frequency error is the spacing to its neighbours over sqrt(12) (the peak is
  somewhere between them).
The ± are standard errors: the per-point standard errors of the curve (`SpeedCurve.sem_mm_s`: the scatter
between repeats, or with one repeat the curve's own point-to-point scatter) propagated through the fit by the
delta method, inflated by sqrt(chi^2/dof) when the points scatter about the fit more than their errors say.
They do not include the shape error of a window that the grid leaves too coarse: `spacing_hz` says how far
apart the points around the peak were (on the paper's 1-kHz grid a peak 0.8 kHz wide is one point).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from labrig.analysis.compare.aggregate import SpeedCurve
from labrig.analysis.compare.regions import RegionOptions, detect_regions

PeakMethod = Literal["lorentzian", "parabola", "grid"]
PeakDirection = Literal["forward", "backward"]


class PeakOptions(BaseModel):
    """How the points around a peak are chosen and fitted."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_points: int = Field(default=5, ge=3, le=15, description="largest number of points fitted around an extreme")
    min_fraction: float = Field(default=0.5, ge=0, lt=1, description="points beyond the first three must reach this "
                                "fraction of the extreme's speed")
    lorentz_min_snr: float = Field(default=3.0, gt=0, description="the Lorentzian form is used when every point of the "
                                   "window is this many standard errors from zero")
    method: Literal["auto", "lorentzian", "parabola"] = "auto"
    regions: RegionOptions = Field(default_factory=lambda: RegionOptions(bootstrap=0),
                                   description="what counts as a significant extreme")


class PeakEstimate(BaseModel):
    """One direction's peak: frequency and signed speed with their standard errors, and how they were found."""

    model_config = ConfigDict(frozen=True)

    direction: PeakDirection
    freq_hz: float
    freq_se_hz: float = Field(description="standard error of the peak frequency")
    speed_mm_s: float = Field(description="signed speed at the peak (negative backward)")
    speed_se_mm_s: float = Field(description="standard error of the peak speed")
    n_points: int = Field(description="points of the curve fitted")
    method: PeakMethod
    spacing_hz: float = Field(description="largest gap between the fitted points (the grid's resolution there)")

    def summary(self) -> dict[str, Any]:
        """The JSON form used by `labrig sessions show --json` (stable keys)."""
        return {"freq_hz": self.freq_hz, "freq_se_hz": self.freq_se_hz, "speed_mm_s": self.speed_mm_s,
                "speed_se_mm_s": self.speed_se_mm_s, "n_points": self.n_points, "method": self.method,
                "spacing_hz": self.spacing_hz}


class PeakSet(BaseModel):
    """The forward and the backward peak of a curve (None where the curve does not move that way)."""

    forward: PeakEstimate | None = None
    backward: PeakEstimate | None = None

    def get(self, direction: PeakDirection) -> PeakEstimate | None:
        return self.forward if direction == "forward" else self.backward


def find_peaks(curve: SpeedCurve, options: PeakOptions | None = None) -> PeakSet:
    """Forward and backward peaks of `curve` (any grid, any number of repeats)."""
    options = options or PeakOptions()
    regions = detect_regions(curve, options.regions)
    found: dict[str, PeakEstimate | None] = {}
    for direction in ("forward", "backward"):
        region = regions.region(direction)
        found[direction] = None if region is None else estimate_peak(
            curve.freq_hz, curve.mean_mm_s, curve.sem_mm_s, region.peak_hz, direction,
            options)
    return PeakSet(forward=found["forward"], backward=found["backward"])


def estimate_peak(freq_hz: np.ndarray, mean_mm_s: np.ndarray, sem_mm_s: np.ndarray, extreme_hz: float,
                  direction: PeakDirection, options: PeakOptions | None = None) -> PeakEstimate:
    """The peak around the point at `extreme_hz` (a point of the curve), fitted through its best neighbours.

    Points with no speed (NaN) are left out; the errors `sem_mm_s` must be positive where there is a speed.
    """
    options = options or PeakOptions()
    sign = 1.0 if direction == "forward" else -1.0
    freqs, values, errors = _valid_points(freq_hz, mean_mm_s, sem_mm_s)
    if freqs.size == 0:
        raise ValueError("the curve has no point with a speed")
    top = int(np.argmin(np.abs(freqs - extreme_hz)))
    grid = _grid_estimate(direction, freqs, values, errors, top)
    windows = _windows(sign * values, top, options.min_fraction, 3 * options.max_points)
    # the usual window first; wider ones when its points cannot show the curvature (a broad, densely sampled top)
    sizes = [n for n in range(options.max_points, len(windows) + 3)] + list(range(options.max_points - 1, 2, -1))
    for size in sizes:
        if size - 3 >= len(windows):
            continue
        estimate = _fit_window(direction, freqs, values, errors, windows[size - 3], options)
        if estimate is not None:
            return estimate
    return grid


def _fit_window(direction: PeakDirection, freqs: np.ndarray, values: np.ndarray, errors: np.ndarray,
                window: np.ndarray, options: PeakOptions) -> PeakEstimate | None:
    """The Lorentzian (where every point is clearly moving) or parabola fit of one window, or None."""
    sign = 1.0 if direction == "forward" else -1.0
    # the vertex may lie up to halfway to the next point outside the window (the window can be one-sided)
    lo, hi = int(window[0]), int(window[-1])
    bounds = (float(freqs[lo] - (freqs[lo] - freqs[lo - 1]) / 2 if lo > 0 else freqs[lo]),
              float(freqs[hi] + (freqs[hi + 1] - freqs[hi]) / 2 if hi + 1 < freqs.size else freqs[hi]))
    eligible = bool(np.all(sign * values[window] > options.lorentz_min_snr * errors[window]))
    if options.method in ("auto", "lorentzian") and eligible:
        fit = _vertex_fit(direction, freqs[window], sign * values[window], errors[window], bounds, inverse=True)
        if fit is not None or options.method == "lorentzian":
            return fit
    if options.method in ("auto", "parabola"):
        return _vertex_fit(direction, freqs[window], sign * values[window], errors[window], bounds, inverse=False)
    return None


def _valid_points(freq_hz: np.ndarray, mean_mm_s: np.ndarray,
                  sem_mm_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    freqs = np.asarray(freq_hz, dtype=float)
    values = np.asarray(mean_mm_s, dtype=float)
    errors = np.asarray(sem_mm_s, dtype=float)
    if not freqs.shape == values.shape == errors.shape:
        raise ValueError("frequencies, speeds and their errors must have one value per point")
    keep = np.isfinite(freqs) & np.isfinite(values)
    order = np.argsort(freqs[keep], kind="stable")
    errors = np.where(np.isfinite(errors) & (errors > 0), errors, np.nan)[keep][order]
    if np.any(np.isnan(errors)):  # a point without an error weighs as much as the least certain one
        fallback = float(np.nanmax(errors)) if np.any(np.isfinite(errors)) else 1.0
        errors = np.where(np.isnan(errors), fallback, errors)
    return freqs[keep][order], values[keep][order], errors


def _windows(signed: np.ndarray, top: int, min_fraction: float, limit: int) -> list[np.ndarray]:
    """Growing windows of 3, 4, ... points around the extreme: first its two neighbours (so it is bracketed),
    then the higher of the next points on either side while it reaches `min_fraction` of the extreme."""
    lo = hi = top
    peak = signed[top]
    grown: list[np.ndarray] = []
    while hi - lo + 1 < limit:
        left = signed[lo - 1] if lo > 0 else -math.inf
        right = signed[hi + 1] if hi + 1 < signed.size else -math.inf
        if lo == top and lo > 0:
            lo -= 1
        elif hi == top and hi + 1 < signed.size:
            hi += 1
        elif max(left, right) == -math.inf or max(left, right) < min_fraction * peak:
            break
        elif left >= right:
            lo -= 1
        else:
            hi += 1
        if hi - lo + 1 >= 3:
            grown.append(np.arange(lo, hi + 1))
    return grown


def _vertex_fit(direction: PeakDirection, freqs: np.ndarray, signed: np.ndarray, errors: np.ndarray,
                bounds: tuple[float, float], inverse: bool) -> PeakEstimate | None:
    """Weighted parabola through `signed` (or through 1/signed); its vertex with delta-method errors, or None
    when it is not a peak of the right sense within `bounds` (Hz)."""
    sign = 1.0 if direction == "forward" else -1.0
    centre = float(freqs[int(np.argmax(signed))])
    scale = float(max(freqs.max() - freqs.min(), 1e-9)) / 2
    x = (freqs - centre) / scale
    if inverse:
        y = 1.0 / signed
        sigma = errors / signed**2
    else:
        y, sigma = signed, errors
    design = np.column_stack([np.ones_like(x), x, x**2]) / sigma[:, None]
    target = y / sigma
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    c, b, a = (float(v) for v in coef)
    if inverse and a <= 0 or not inverse and a >= 0:
        return None  # not a peak of the right sense
    try:
        cov = np.linalg.inv(design.T @ design)
    except np.linalg.LinAlgError:
        return None
    dof = freqs.size - 3
    chi2 = float(np.sum((design @ coef - target) ** 2))
    if dof > 0:
        cov = cov * max(1.0, chi2 / dof)
    x0 = -b / (2 * a)
    if not (bounds[0] <= centre + x0 * scale <= bounds[1]):
        return None
    top = c - b * b / (4 * a)
    grad_x0 = np.array([0.0, -1 / (2 * a), b / (2 * a * a)])
    grad_top = np.array([1.0, -b / (2 * a), b * b / (4 * a * a)])
    x0_se = math.sqrt(max(float(grad_x0 @ cov @ grad_x0), 0.0))
    top_se = math.sqrt(max(float(grad_top @ cov @ grad_top), 0.0))
    if inverse:
        if top <= 0:
            return None
        speed, speed_se = 1.0 / top, top_se / top**2
    else:
        speed, speed_se = top, top_se
    return PeakEstimate(direction=direction, freq_hz=centre + x0 * scale, freq_se_hz=x0_se * scale,
                        speed_mm_s=sign * speed, speed_se_mm_s=speed_se, n_points=int(freqs.size),
                        method="lorentzian" if inverse else "parabola",
                        spacing_hz=float(np.max(np.diff(freqs))))


def _grid_estimate(direction: PeakDirection, freqs: np.ndarray, values: np.ndarray, errors: np.ndarray,
                   top: int) -> PeakEstimate:
    """The extreme point itself; the peak lies somewhere within half a spacing of it on either side."""
    gaps = np.diff(freqs[max(top - 1, 0): top + 2])
    spacing = float(gaps.max()) if gaps.size else 0.0
    return PeakEstimate(direction=direction, freq_hz=float(freqs[top]), freq_se_hz=spacing / math.sqrt(12),
                        speed_mm_s=float(values[top]), speed_se_mm_s=float(errors[top]), n_points=1,
                        method="grid", spacing_hz=spacing)


def peaks_summary(peaks: PeakSet) -> dict[str, Any]:
    """`forward_peak` and `backward_peak` as JSON-ready dicts (None where there is none)."""
    return {f"{d}_peak": (p.summary() if p is not None else None)
            for d, p in (("forward", peaks.forward), ("backward", peaks.backward))}


__all__ = ["PeakEstimate", "PeakMethod", "PeakOptions", "PeakSet", "estimate_peak", "find_peaks", "peaks_summary"]
