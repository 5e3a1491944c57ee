"""Everything the report shows about one session, loaded and computed once: measured and predicted curves,
regions and residuals, stored fits, resonances, per-step path thumbnails with their quality flags."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from labrig.analysis.compare import (
    ComparisonRow,
    CurveResiduals,
    RegionSet,
    SpeedCurve,
    compare_regions,
    curve_from_model,
    curve_residuals,
    detect_regions,
)
from labrig.analysis.model import resonances
from labrig.analysis.plots import ModelCurve, PathThumb, SpeedSeries
from labrig.data.session import SessionData
from labrig.data.tables import MIN_FOUND_SHARE, as_quality, step_quality
from labrig.errors import SessionError
from labrig.predictions import STEADY_MAX_DURATION_S
from labrig.report.session_fit import StoredFit
from labrig.robot import RobotProfile
from labrig.session.manifest import SessionManifest
from labrig.session.store import Session

__all__ = ["MIN_FOUND_SHARE", "FitView", "SessionView", "SteadyView", "StepView", "load_view", "step_quality"]


@dataclass(frozen=True)
class FitView:
    """A stored fit with its curve and how well it matches the measurement."""

    stored: StoredFit
    curve: ModelCurve
    regions: RegionSet
    residuals: CurveResiduals | None


@dataclass(frozen=True)
class SteadyView:
    """The nominal model's steady-state curve (`labrig report --steady`) and the measurement's residuals to it."""

    curve: ModelCurve
    residuals: CurveResiduals | None
    unsteady: int  # plan frequencies without a steady speed (breakdown or unsettled)
    max_duration_s: float


@dataclass(frozen=True)
class StepView:
    """One recorded step as the report lists it."""

    run: int
    freq_hz: float
    step_id: str
    thumb: PathThumb


@dataclass(frozen=True)
class SessionView:
    session: Session
    manifest: SessionManifest
    profile: RobotProfile
    curve: SpeedCurve | None
    nominal: ModelCurve
    predicted_regions: RegionSet
    measured_regions: RegionSet | None
    comparison: list[ComparisonRow]
    residuals: CurveResiduals | None
    resonances_hz: dict[str, float]
    steady: SteadyView | None = None
    fits: list[FitView] = field(default_factory=list)
    unreadable_fits: list[str] = field(default_factory=list)
    steps: list[StepView] = field(default_factory=list)

    @property
    def session_id(self) -> str:
        return self.manifest.session_id

    @property
    def label(self) -> str:
        return self.manifest.robot_name if "/" not in self.manifest.robot_name else self.session_id

    @property
    def steps_planned(self) -> int:
        return self.manifest.plan.n_steps

    def series(self, label: str | None = None) -> SpeedSeries:
        """This session on the speed plot: measured points, nominal and fitted curves, resonances, regions."""
        steady = [self.steady.curve] if self.steady is not None else []
        return SpeedSeries(label=label or self.label, measured=self.curve,
                           models=[self.nominal] + steady + [f.curve for f in self.fits],
                           resonances_hz=self.resonances_hz, regions=self.measured_regions)


def load_view(session: Session | SessionData) -> SessionView:
    """The session's manifest, speeds, predictions, fits and tracks compared, all read through `SessionData` (the
    notebook API), so the report's statistics are the API's."""
    data = session if isinstance(session, SessionData) else SessionData(session)
    store = data._session  # noqa: SLF001 - the report is labrig's own reader of the same session
    manifest = data.manifest
    profile = data.robot
    plan_freqs, plan_speeds, fine_freqs, fine_speeds = _nominal_predictions(data, profile)
    nominal = ModelCurve("model (nominal): paper's 2-ms transient", fine_freqs, fine_speeds, kind="nominal")
    predicted_regions = detect_regions(curve_from_model(plan_freqs, plan_speeds))
    curve = data.curve
    measured_regions = data.regions
    comparison = compare_regions(measured_regions or RegionSet(), predicted_regions)
    residuals = curve_residuals(curve, plan_freqs, plan_speeds) if curve is not None else None
    fits = [_fit_view(fit.stored, fit.predictions, curve) for fit in data.fits.values()]
    return SessionView(
        session=store, manifest=manifest, profile=profile, curve=curve, nominal=nominal,
        predicted_regions=predicted_regions, measured_regions=measured_regions, comparison=comparison,
        residuals=residuals, resonances_hz=resonances(profile.params).frequencies_hz(),
        steady=_steady_view(data, curve), fits=fits, unreadable_fits=data.unreadable_fits, steps=_steps(data),
    )


def _nominal_predictions(data: SessionData, profile: RobotProfile) -> tuple[np.ndarray, ...]:
    """The stored nominal predictions (plan grid, fine grid); computed afresh if the session has none."""
    stored = data.predictions
    table = stored[stored["model"] == "nominal"]
    if table.empty:
        from labrig.sweep import predictions_table

        table = predictions_table(profile, data.plan)
    plan = table[table["grid"] == "plan"].sort_values("freq_hz")
    fine = table[table["grid"] == "fine"].sort_values("freq_hz")
    fine = plan if fine.empty else fine
    return (plan["freq_hz"].to_numpy(float), plan["speed_mm_s"].to_numpy(float),
            fine["freq_hz"].to_numpy(float), fine["speed_mm_s"].to_numpy(float))


def _steady_view(data: SessionData, measured: SpeedCurve | None) -> SteadyView | None:
    """The stored steady-state prediction as a curve with residuals, or None when it was not computed."""
    stored = data.predictions
    table = stored[stored["model"] == "steady"]
    if table.empty:
        return None
    plan = table[table["grid"] == "plan"].sort_values("freq_hz")
    fine = table[table["grid"] == "fine"].sort_values("freq_hz")
    fine = plan if fine.empty else fine
    curve = ModelCurve(f"model (nominal): steady state ({STEADY_MAX_DURATION_S * 1e3:g}-ms runs)",
                       fine["freq_hz"].to_numpy(float), fine["speed_mm_s"].to_numpy(float), kind="fitted")
    plan_f, plan_v = plan["freq_hz"].to_numpy(float), plan["speed_mm_s"].to_numpy(float)
    steady = np.isfinite(plan_v)
    residuals = None
    if measured is not None and steady.any():  # frequencies without a steady speed (NaN) drop out
        residuals = curve_residuals(measured, plan_f, plan_v)
    return SteadyView(curve=curve, residuals=residuals, unsteady=int((~steady).sum()),
                      max_duration_s=STEADY_MAX_DURATION_S)


def _fit_view(stored: StoredFit, table: pd.DataFrame, measured: SpeedCurve | None) -> FitView:
    plan = table[table["grid"] == "plan"].sort_values("freq_hz")
    fine = table[table["grid"] == "fine"].sort_values("freq_hz")
    fine = plan if fine.empty else fine
    r = stored.result
    label = f"{stored.name}: {stored.label}, fitted {r.freq_lo_hz / 1e3:g}–{r.freq_hi_hz / 1e3:g} kHz"
    curve = ModelCurve(label, fine["freq_hz"].to_numpy(float), fine["speed_mm_s"].to_numpy(float), kind="fitted")
    plan_f, plan_v = plan["freq_hz"].to_numpy(float), plan["speed_mm_s"].to_numpy(float)
    residuals = None
    if measured is not None and plan_f.size:
        residuals = curve_residuals(measured.select(plan_f[0], plan_f[-1]), plan_f, plan_v)
    return FitView(stored=stored, curve=curve, regions=detect_regions(curve_from_model(plan_f, plan_v)),
                   residuals=residuals)


def _steps(data: SessionData) -> list[StepView]:
    """Every step in force, with its path thumbnail; quality and flags as `SessionData.speeds` has them."""
    speeds = data.speeds.set_index("step_id") if len(data.speeds) else None
    records = data.steps
    records = records[records["in_force"]].sort_values(["run", "freq_hz"], kind="stable")
    rows = zip(records["run"].astype(int).tolist(), records["freq_hz"].astype(float).tolist(),
               records["step_id"].astype(str).tolist(), strict=True)
    return [StepView(run, freq_hz, step_id, _thumb(data, step_id, freq_hz, speeds)) for run, freq_hz, step_id in rows]


def _thumb(data: SessionData, step_id: str, freq_hz: float, speeds: pd.DataFrame | None) -> PathThumb:
    label = f"{freq_hz / 1e3:g} kHz"
    row = speeds.loc[step_id] if speeds is not None and step_id in speeds.index else None
    if row is None:
        quality, flags = step_quality(None, False)
        speed = None
    else:
        quality, flags = as_quality(row["quality"]), [f for f in str(row["flags"] or "").split("; ") if f]
        speed = row["speed_mm_s"]
    note = f"{speed:+.1f} mm/s" if isinstance(speed, (int, float)) and math.isfinite(speed) else ""
    try:
        track = data.track(step_id) if row is not None else None
    except SessionError:
        track = None
    if track is None:
        return PathThumb(label, np.empty(0), np.empty(0), np.empty(0, bool), quality, flags, note)
    return PathThumb(label, track["x_mm"].to_numpy(float), track["y_mm"].to_numpy(float),
                     track["found"].to_numpy(bool), quality, flags, note)
