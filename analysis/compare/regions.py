"""Forward region, gap and backward region of a speed curve, with bounds and peaks, robust to repeat scatter.

A frequency counts as moving in a direction when its mean speed is significant against the scatter between
repeats (|mean| > sigma · sem and above an absolute floor) and reaches a fraction of that direction's peak.
With one repeat the scatter is the curve's own point-to-point scatter and sigma is raised so that noise alone
passes anywhere on the curve with 1 % probability only.
A region is the run of such frequencies around the direction's peak, bridging holes of up to `max_hole`
frequencies (a lost step or one noisy dip) but never a frequency moving the other way. The peak frequency's
uncertainty is the spread of the peak over bootstrap resamples of whole repeats.
A noiseless curve (a model prediction: one row, no scatter) has no standard error to be significant against, so
a direction is named there only where it reaches `rel_floor` of the curve's largest |speed| (a -0.5 mm/s wiggle
beside a +38 mm/s peak is not a backward band).
"""

from __future__ import annotations

import warnings
from statistics import NormalDist
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from labrig.analysis.compare.aggregate import SpeedCurve

Direction = Literal["forward", "backward"]


class RegionOptions(BaseModel):
    """Thresholds of region detection; the defaults suit 3–10 repeats on a 1 kHz grid."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sigma: float = Field(3.0, ge=0, description="a point moves if |mean| exceeds this many standard errors")
    abs_floor_mm_s: float = Field(0.5, ge=0, description="... and this absolute speed")
    rel_floor: float = Field(0.15, ge=0, lt=1, description="... and this fraction of its direction's peak")
    max_hole: int = Field(1, ge=0, description="longest run of non-moving points bridged inside a region")
    single_repeat_false_band: float = Field(0.01, gt=0, lt=1, description="one repeat: chance that pure noise "
                                            "passes as a band anywhere on the curve (sets the sigma used)")
    bootstrap: int = Field(200, ge=0, description="bootstrap resamples of the repeats for the peak's spread")
    seed: int = 0


class Region(BaseModel):
    """One direction's band: its bounds on the frequency grid and its peak."""

    direction: Direction
    lo_hz: float
    hi_hz: float
    peak_hz: float
    peak_hz_err: float = Field(description="1-sigma spread of the peak frequency over resampled repeats")
    peak_mm_s: float
    peak_err_mm_s: float
    n_points: int

    @property
    def width_hz(self) -> float:
        return self.hi_hz - self.lo_hz


class Gap(BaseModel):
    """The band between the two regions, from the end of the lower one to the start of the upper one."""

    lo_hz: float
    hi_hz: float
    max_abs_mm_s: float | None = Field(description="largest |mean speed| strictly inside the gap")

    @property
    def width_hz(self) -> float:
        return self.hi_hz - self.lo_hz


class RegionSet(BaseModel):
    """What a speed curve shows: a forward region, a backward region, and the gap between them."""

    forward: Region | None = None
    backward: Region | None = None
    gap: Gap | None = None

    def region(self, direction: Direction) -> Region | None:
        return self.forward if direction == "forward" else self.backward


def detect_regions(curve: SpeedCurve, options: RegionOptions | None = None) -> RegionSet:
    """Find the forward and backward regions of `curve` and the gap between them."""
    options = options or RegionOptions()
    if curve.repeats < 2 and np.any(curve.sem_mm_s > 0):
        # One repeat: the scatter comes from the curve itself, so guard every point at once: a threshold that
        # pure noise exceeds anywhere on the curve with probability `single_repeat_false_band` only.
        tail = options.single_repeat_false_band / (2 * max(1, int(np.sum(curve.valid))))
        options = options.model_copy(update={"sigma": max(options.sigma, NormalDist().inv_cdf(1 - tail))})
    labels = _classify(curve.mean_mm_s, curve.sem_mm_s, options)
    if curve.repeats < 2 and not np.any(np.nan_to_num(curve.sem_mm_s) > 0):  # noiseless: against the whole curve
        magnitude = np.where(np.isfinite(curve.mean_mm_s), np.abs(curve.mean_mm_s), 0.0)
        labels[magnitude < options.rel_floor * float(np.max(magnitude, initial=0.0))] = 0
    regions: dict[str, Region | None] = {}
    spans: dict[str, tuple[int, int]] = {}
    directions: tuple[tuple[Direction, int], ...] = (("forward", 1), ("backward", -1))
    for direction, sign in directions:
        members = np.flatnonzero(labels == sign)
        if members.size == 0:
            regions[direction] = None
            continue
        peak = int(members[np.argmax(sign * curve.mean_mm_s[members])])
        lo, hi = _grow(labels, peak, sign, options.max_hole)
        spans[direction] = (lo, hi)
        regions[direction] = _region(curve, direction, sign, lo, hi, peak, options)
    return RegionSet(forward=regions["forward"], backward=regions["backward"], gap=_gap(curve, spans))


def _classify(mean: np.ndarray, sem: np.ndarray, options: RegionOptions) -> np.ndarray:
    """+1 (forward), -1 (backward) or 0 (not moving, or no data) for each frequency."""
    finite = np.isfinite(mean)
    magnitude = np.where(finite, np.abs(mean), 0.0)
    threshold = np.fmax(options.sigma * np.nan_to_num(sem, nan=0.0), options.abs_floor_mm_s)
    signs = np.where(finite & (magnitude > threshold), np.sign(np.nan_to_num(mean)), 0.0).astype(int)
    for sign in (1, -1):
        moving = signs == sign
        if moving.any():
            peak = float(np.max(magnitude[moving]))
            signs[moving & (magnitude < options.rel_floor * peak)] = 0
    return signs


def _grow(labels: np.ndarray, start: int, sign: int, max_hole: int) -> tuple[int, int]:
    """Index bounds of the run of `sign` labels around `start`, bridging short holes of zeros."""
    bounds = []
    for step in (-1, 1):
        edge = start
        i = start + step
        hole = 0
        while 0 <= i < labels.size and labels[i] != -sign:
            if labels[i] == sign:
                edge, hole = i, 0
            else:
                hole += 1
                if hole > max_hole:
                    break
            i += step
        bounds.append(edge)
    return bounds[0], bounds[1]


def _region(curve: SpeedCurve, direction: Direction, sign: int, lo: int, hi: int, peak: int,
            options: RegionOptions) -> Region:
    inside = slice(lo, hi + 1)
    peak_freqs = _bootstrap_peaks(curve.samples[:, inside], curve.freq_hz[inside], sign, options)
    spread = float(np.std(peak_freqs)) if peak_freqs.size > 1 else 0.0
    return Region(
        direction=direction, lo_hz=float(curve.freq_hz[lo]), hi_hz=float(curve.freq_hz[hi]),
        peak_hz=float(curve.freq_hz[peak]), peak_hz_err=spread, peak_mm_s=float(curve.mean_mm_s[peak]),
        peak_err_mm_s=float(np.nan_to_num(curve.sem_mm_s[peak])), n_points=int(np.sum(curve.valid[inside])),
    )


def _bootstrap_peaks(samples: np.ndarray, freqs: np.ndarray, sign: int, options: RegionOptions) -> np.ndarray:
    """Peak frequency of the mean over repeats drawn with replacement, one per resample."""
    repeats = samples.shape[0]
    if repeats < 2 or options.bootstrap == 0:
        return np.empty(0)
    rng = np.random.default_rng(options.seed)
    picks = rng.integers(0, repeats, size=(options.bootstrap, repeats))
    with warnings.catch_warnings():  # a resample may hold only lost steps at some frequency
        warnings.simplefilter("ignore", category=RuntimeWarning)
        means = np.nanmean(samples[picks], axis=1)  # (resamples, frequencies)
    scored = np.where(np.isfinite(means), sign * means, -np.inf)
    usable = np.isfinite(scored).any(axis=1)
    return freqs[np.argmax(scored[usable], axis=1)]


def _gap(curve: SpeedCurve, spans: dict[str, tuple[int, int]]) -> Gap | None:
    if len(spans) < 2:
        return None
    (lower_lo, lower_hi), (upper_lo, upper_hi) = sorted(spans.values())
    if upper_lo <= lower_hi:
        return None
    between = curve.mean_mm_s[lower_hi + 1:upper_lo]
    between = between[np.isfinite(between)]
    return Gap(lo_hz=float(curve.freq_hz[lower_hi]), hi_hz=float(curve.freq_hz[upper_lo]),
               max_abs_mm_s=float(np.max(np.abs(between))) if between.size else None)
