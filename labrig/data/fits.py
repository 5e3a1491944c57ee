"""A stored fit (`analyses/<name>/fit.json`) as a notebook reads it: parameters with errors, correlation, χ²."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from typing import TYPE_CHECKING

import pandas as pd

if TYPE_CHECKING:
    from labrig.report.session_fit import StoredFit

_PARAM_COLUMNS = ["value", "err", "nominal", "unit", "determined"]


@dataclass(frozen=True)
class FitData:
    """One stored fit: what was fitted over which range and curve, the estimates (1σ, see `uncertainty`), the
    correlation between fitted parameters, the fit's χ², and the fitted model's predictions."""

    name: str
    created_utc: datetime
    curve: str  # "transient" (the paper's 2-ms runs) or "steady"
    freq_lo_hz: float
    freq_hi_hz: float
    params: pd.DataFrame  # index: parameter; value, err (1σ or NaN), nominal, unit, determined
    correlation: pd.DataFrame  # fitted × fitted
    chi2: float
    dof: int
    error_scale: float
    n_points: int
    repeats: int
    uncertainty: str  # what the ± means, in words
    resonances_hz: dict[str, float]
    predictions: pd.DataFrame  # freq_hz, speed_mm_s, grid ("plan"/"fine") of the fitted model
    stored: StoredFit  # everything in fit.json

    @property
    def chi2_reduced(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.nan


def fit_data(stored: StoredFit, predictions: pd.DataFrame) -> FitData:
    """The notebook's view of one stored fit and its predictions table."""
    r = stored.result
    rows = {e.name: [e.value, math.nan if e.err is None else e.err, e.nominal, e.unit, e.determined]
            for e in r.estimates}
    if not rows:  # a fit written before per-parameter estimates were stored
        rows["kappa"] = [r.kappa, math.nan if r.kappa_err is None else r.kappa_err, r.kappa_nominal, "N·m/rad", True]
    params = pd.DataFrame.from_dict(rows, orient="index", columns=_PARAM_COLUMNS)
    params.index.name = "param"
    params = params.astype({"value": float, "err": float, "nominal": float, "determined": bool})
    fitted = list(r.fitted)
    if r.correlation and len(r.correlation) == len(fitted):
        correlation = pd.DataFrame(r.correlation, index=fitted, columns=fitted, dtype=float)
    else:
        correlation = pd.DataFrame(float("nan"), index=fitted, columns=fitted)
        for name in fitted:
            correlation.loc[name, name] = 1.0
    return FitData(
        name=stored.name, created_utc=stored.created_utc, curve=r.curve, freq_lo_hz=r.freq_lo_hz,
        freq_hi_hz=r.freq_hi_hz, params=params, correlation=correlation, chi2=r.chi2, dof=r.dof,
        error_scale=r.error_scale, n_points=r.n_points, repeats=r.repeats, uncertainty=r.uncertainty_note,
        resonances_hz=dict(stored.resonances_hz), predictions=predictions.copy(), stored=stored,
    )
