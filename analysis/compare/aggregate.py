"""Repeats of a sweep aggregated per frequency: mean, scatter between repeats, and an effective standard error."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from labrig.analysis.errors import AnalysisError

_NEEDED = ("run", "freq_hz", "speed_mm_s")


@dataclass(frozen=True)
class SpeedCurve:
    """Speed against frequency with its per-repeat samples; arrays are aligned on `freq_hz` (ascending).

    `sem_mm_s` is the standard error used for significance and fit weights: the scatter between repeats,
    floored by the median scatter of the sweep and by the tracking error, divided by sqrt(repeats), so that
    three lucky repeats that happen to agree cannot make one point look infinitely precise.

    With one repeat there is no scatter between repeats: `tracking_se_mm_s` (how well the dot was followed, far
    below the real run-to-run scatter) is all that is known per point, and `sem_mm_s` is floored by the
    point-to-point scatter of the curve itself so that significance tests do not take noise for a band.
    `error_kind` says which: "std between repeats" or "tracking-only".
    """

    freq_hz: np.ndarray
    mean_mm_s: np.ndarray
    std_mm_s: np.ndarray
    sem_mm_s: np.ndarray
    n: np.ndarray
    samples: np.ndarray  # (repeats, frequencies), NaN where a step has no speed
    tracking_se_mm_s: np.ndarray | None = None  # RMS of the per-step tracking standard errors

    @property
    def repeats(self) -> int:
        return int(self.samples.shape[0])

    @property
    def error_kind(self) -> str:
        """What the curve's error bars are: the scatter between repeats, or only the tracking error."""
        return "std between repeats" if self.repeats >= 2 else "tracking-only"

    @property
    def sem_kind(self) -> str:
        """What `sem_mm_s` (the ± of peak speeds, the significance tests' unit) is."""
        if self.repeats >= 2:
            return f"standard error between {self.repeats} repeats"
        return "standard error from the curve's point-to-point scatter (1 repeat, no repeat scatter known)"

    @property
    def bars_mm_s(self) -> np.ndarray:
        """Error bars to draw: std between repeats, or (one repeat) the tracking-only standard error."""
        if self.repeats >= 2:
            return np.nan_to_num(self.std_mm_s, nan=0.0)
        tracking = self.tracking_se_mm_s if self.tracking_se_mm_s is not None else np.zeros(self.freq_hz.size)
        return np.nan_to_num(tracking, nan=0.0)

    def select(self, lo_hz: float | None = None, hi_hz: float | None = None) -> SpeedCurve:
        """The part of the curve with lo_hz <= f <= hi_hz (either bound may be open)."""
        keep = np.ones(self.freq_hz.size, dtype=bool)
        if lo_hz is not None:
            keep &= self.freq_hz >= lo_hz - 1e-9
        if hi_hz is not None:
            keep &= self.freq_hz <= hi_hz + 1e-9
        tracking = None if self.tracking_se_mm_s is None else self.tracking_se_mm_s[keep]
        return SpeedCurve(self.freq_hz[keep], self.mean_mm_s[keep], self.std_mm_s[keep], self.sem_mm_s[keep],
                          self.n[keep], self.samples[:, keep], tracking)

    @property
    def valid(self) -> np.ndarray:
        """Frequencies where at least one repeat gave a speed."""
        return self.n > 0

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame({"freq_hz": self.freq_hz, "mean_mm_s": self.mean_mm_s, "std_mm_s": self.std_mm_s,
                             "sem_mm_s": self.sem_mm_s, "n": self.n})


def aggregate_repeats(speeds: pd.DataFrame) -> SpeedCurve:
    """Per-frequency mean ± std over repeats of a `speeds.csv` table (lost steps, NaN speed, are left out)."""
    missing = [c for c in _NEEDED if c not in speeds.columns]
    if missing:
        raise AnalysisError(f"speed table lacks column(s) {', '.join(missing)} — give a labrig speeds.csv table")
    if speeds.empty:
        raise AnalysisError("speed table is empty — the session has no analysed steps yet; run the analysis first")
    table = speeds.assign(freq_hz=speeds["freq_hz"].astype(float).round(3),
                          speed_mm_s=pd.to_numeric(speeds["speed_mm_s"], errors="coerce"))
    wide = table.pivot_table(index="run", columns="freq_hz", values="speed_mm_s", aggfunc="mean", dropna=False)
    freqs = np.array(sorted(table["freq_hz"].unique()), dtype=float)
    samples = wide.reindex(columns=freqs).to_numpy(dtype=float)
    n = np.sum(np.isfinite(samples), axis=0)
    with warnings.catch_warnings():  # a frequency where every repeat was lost has an empty mean
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean = np.nanmean(samples, axis=0)
        std = np.where(n >= 2, np.nanstd(samples, axis=0, ddof=1), np.nan)
    tracking = _tracking_error(table, freqs)
    sem = _effective_sem(std, n, tracking)
    if samples.shape[0] < 2:
        sem = np.where(n > 0, np.fmax(sem, point_scatter(mean)), np.nan)
    return SpeedCurve(freqs, mean, std, sem, n, samples, tracking)


def point_scatter(values: np.ndarray) -> float:
    """Robust scatter of a single curve about its smooth trend: the median absolute second difference,
    scaled to one point's standard deviation for white noise (a second difference of white noise has
    variance 6 sigma^2; 1.4826 turns a median absolute deviation into a sigma)."""
    finite = np.asarray(values, float)[np.isfinite(values)]
    if finite.size < 3:
        return 0.0
    second = np.diff(finite, 2)
    return float(1.4826 * np.median(np.abs(second)) / np.sqrt(6.0))


def curve_from_model(freq_hz: np.ndarray, speed_mm_s: np.ndarray) -> SpeedCurve:
    """A noiseless curve (a model prediction) in the same form as a measurement, sorted by frequency."""
    order = np.argsort(np.asarray(freq_hz, dtype=float))
    freqs = np.asarray(freq_hz, dtype=float)[order]
    speed = np.asarray(speed_mm_s, dtype=float)[order]
    zeros = np.zeros_like(speed)
    n = np.isfinite(speed).astype(int)
    return SpeedCurve(freqs, speed, zeros, zeros, n, speed[None, :])


def _tracking_error(table: pd.DataFrame, freqs: np.ndarray) -> np.ndarray:
    """Root-mean-square of the per-step tracking standard errors at each frequency (0 when not recorded)."""
    if "speed_se_mm_s" not in table.columns:
        return np.zeros(freqs.size)
    se = pd.to_numeric(table["speed_se_mm_s"], errors="coerce")
    rms = (se**2).groupby(table["freq_hz"]).mean().pow(0.5)
    return rms.reindex(freqs).fillna(0.0).to_numpy(dtype=float)


def _effective_sem(std: np.ndarray, n: np.ndarray, tracking: np.ndarray) -> np.ndarray:
    scattered = std[np.isfinite(std)]
    pooled = float(np.median(scattered)) if scattered.size else 0.0
    sigma = np.fmax(np.fmax(np.nan_to_num(std, nan=0.0), pooled), tracking)
    return np.where(n > 0, sigma / np.sqrt(np.maximum(n, 1)), np.nan)

