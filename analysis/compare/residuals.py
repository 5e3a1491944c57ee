"""Residuals of a measurement against a prediction: region by region, and over the whole curve."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel

from labrig.analysis.compare.aggregate import SpeedCurve
from labrig.analysis.compare.regions import RegionSet

_REGION_QUANTITIES = (("lower bound", "Hz", "lo_hz", None), ("upper bound", "Hz", "hi_hz", None),
                      ("peak frequency", "Hz", "peak_hz", "peak_hz_err"),
                      ("peak speed", "mm/s", "peak_mm_s", "peak_err_mm_s"))


class ComparisonRow(BaseModel):
    """One feature's quantity, measured against predicted; `residual` is measured − predicted."""

    feature: str
    quantity: str
    unit: str
    measured: float | None
    measured_err: float | None = None
    predicted: float | None
    residual: float | None

    @property
    def relative(self) -> float | None:
        if self.residual is None or not self.predicted:
            return None
        return self.residual / abs(self.predicted)


class CurveResiduals(BaseModel):
    """Whole-curve agreement at the measured frequencies (speeds in mm/s)."""

    n: int
    bias_mm_s: float
    rms_mm_s: float
    max_abs_mm_s: float
    chi2_reduced: float | None = None


def compare_regions(measured: RegionSet, predicted: RegionSet) -> list[ComparisonRow]:
    """Bounds, peak frequency and peak speed of each region, and the gap's bounds, measured against predicted."""
    rows: list[ComparisonRow] = []
    for feature in ("forward", "backward"):
        meas, pred = measured.region(feature), predicted.region(feature)
        for quantity, unit, attr, err in _REGION_QUANTITIES:
            rows.append(_row(feature, quantity, unit,
                             getattr(meas, attr) if meas else None,
                             getattr(meas, err) if meas and err else None,
                             getattr(pred, attr) if pred else None))
    for quantity, attr in (("lower bound", "lo_hz"), ("upper bound", "hi_hz")):
        rows.append(_row("gap", quantity, "Hz", getattr(measured.gap, attr) if measured.gap else None, None,
                         getattr(predicted.gap, attr) if predicted.gap else None))
    return rows


def predicted_at(freq_hz: np.ndarray, pred_freq_hz: np.ndarray, pred_mm_s: np.ndarray) -> np.ndarray:
    """The prediction interpolated at `freq_hz`; NaN outside the predicted range."""
    order = np.argsort(pred_freq_hz)
    xs, ys = np.asarray(pred_freq_hz, float)[order], np.asarray(pred_mm_s, float)[order]
    values = np.interp(freq_hz, xs, ys)
    outside = (freq_hz < xs[0] - 1e-9) | (freq_hz > xs[-1] + 1e-9)
    return np.where(outside, np.nan, values)


def curve_residuals(measured: SpeedCurve, pred_freq_hz: np.ndarray, pred_mm_s: np.ndarray) -> CurveResiduals:
    """Bias, RMS and largest residual of the mean speeds; reduced chi² against the effective standard errors."""
    predicted = predicted_at(measured.freq_hz, pred_freq_hz, pred_mm_s)
    residual = measured.mean_mm_s - predicted
    usable = np.isfinite(residual)
    if not usable.any():
        return CurveResiduals(n=0, bias_mm_s=float("nan"), rms_mm_s=float("nan"), max_abs_mm_s=float("nan"))
    r = residual[usable]
    sem = measured.sem_mm_s[usable]
    weighted = np.isfinite(sem) & (sem > 0)
    chi2 = float(np.mean((r[weighted] / sem[weighted]) ** 2)) if weighted.any() else None
    return CurveResiduals(n=int(r.size), bias_mm_s=float(np.mean(r)), rms_mm_s=float(np.sqrt(np.mean(r**2))),
                          max_abs_mm_s=float(np.max(np.abs(r))), chi2_reduced=chi2)


def _row(feature: str, quantity: str, unit: str, measured: float | None, measured_err: float | None,
         predicted: float | None) -> ComparisonRow:
    residual = measured - predicted if measured is not None and predicted is not None else None
    return ComparisonRow(feature=feature, quantity=quantity, unit=unit, measured=measured,
                         measured_err=measured_err, predicted=predicted, residual=residual)
