"""Everything the report shows about one session, loaded and computed once: measured and predicted curves,
regions and residuals, stored fits, resonances, per-step path thumbnails with their quality flags."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from labrig.analysis.compare import (
    ComparisonRow,
    CurveResiduals,
    RegionSet,
    SpeedCurve,
    aggregate_repeats,
    compare_regions,
    curve_from_model,
    curve_residuals,
    detect_regions,
)
from labrig.analysis.model import resonances
from labrig.analysis.plots import ModelCurve, PathThumb, SpeedSeries
from labrig.predictions import STEADY_MAX_DURATION_S, read_steady_predictions
from labrig.report.session_fit import StoredFit, load_fits, session_profile
from labrig.robot import RobotProfile
from labrig.session.manifest import SessionManifest
from labrig.session.store import Session

#: Shown as a flag when fewer than this share of a step's frames had the dot.
MIN_FOUND_SHARE = 0.9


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


def load_view(session: Session) -> SessionView:
    """Read the session's manifest, speeds, predictions, fits and tracks, and compare them."""
    manifest = session.manifest
    profile = session_profile(session)
    plan_freqs, plan_speeds, fine_freqs, fine_speeds = _nominal_predictions(session, profile)
    nominal = ModelCurve("model (nominal): paper's 2-ms transient", fine_freqs, fine_speeds, kind="nominal")
    predicted_regions = detect_regions(curve_from_model(plan_freqs, plan_speeds))
    speeds = session.speeds()
    curve = aggregate_repeats(speeds) if speeds["speed_mm_s"].notna().any() else None
    measured_regions = detect_regions(curve) if curve is not None else None
    comparison = compare_regions(measured_regions or RegionSet(), predicted_regions)
    residuals = curve_residuals(curve, plan_freqs, plan_speeds) if curve is not None else None
    unreadable: list[str] = []
    fits = [_fit_view(stored, table, curve) for stored, table in load_fits(session, unreadable)]
    return SessionView(
        session=session, manifest=manifest, profile=profile, curve=curve, nominal=nominal,
        predicted_regions=predicted_regions, measured_regions=measured_regions, comparison=comparison,
        residuals=residuals, resonances_hz=resonances(profile.params).frequencies_hz(),
        steady=_steady_view(session, curve),
        fits=fits, unreadable_fits=unreadable,
        steps=_steps(session),
    )


def _nominal_predictions(session: Session, profile: RobotProfile) -> tuple[np.ndarray, ...]:
    """The stored nominal predictions (plan grid, fine grid); computed afresh if the session has none."""
    table = session.predictions()
    if table.empty:
        from labrig.sweep import predictions_table

        table = predictions_table(profile, session.manifest.plan)
    plan = table[table["grid"] == "plan"].sort_values("freq_hz")
    fine = table[table["grid"] == "fine"].sort_values("freq_hz")
    fine = plan if fine.empty else fine
    return (plan["freq_hz"].to_numpy(float), plan["speed_mm_s"].to_numpy(float),
            fine["freq_hz"].to_numpy(float), fine["speed_mm_s"].to_numpy(float))


def _steady_view(session: Session, measured: SpeedCurve | None) -> SteadyView | None:
    """The stored steady-state prediction as a curve with residuals, or None when it was not computed."""
    table = read_steady_predictions(session.path)
    if table is None:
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


def _steps(session: Session) -> list[StepView]:
    summaries = session.step_summaries(session.path)
    records = sorted(session.steps(), key=lambda r: (r.run, r.freq_hz))
    return [StepView(r.run, r.freq_hz, r.step_id,
                     _thumb(session, r.step_id, r.freq_hz, summaries.get(r.step_id))) for r in records]


def _thumb(session: Session, step_id: str, freq_hz: float, summary: dict[str, Any] | None) -> PathThumb:
    label = f"{freq_hz / 1e3:g} kHz"
    track = _read_track(session.read_track(session.path, step_id))
    quality, flags = step_quality(summary, track is not None)
    speed = (summary or {}).get("speed_mm_s")
    note = f"{speed:+.1f} mm/s" if isinstance(speed, (int, float)) and math.isfinite(speed) else ""
    if track is None:
        return PathThumb(label, np.empty(0), np.empty(0), np.empty(0, bool), quality, flags, note)
    return PathThumb(label, track["x_mm"].to_numpy(float), track["y_mm"].to_numpy(float),
                     track["found"].to_numpy(bool), quality, flags, note)


def step_quality(summary: dict[str, Any] | None, has_track: bool) -> tuple[str, list[str]]:
    """'ok', 'warn' or 'lost' and the flags behind it, from a step's tracking summary."""
    if summary is None:
        return "lost", ["not analysed"]
    flags = [str(w) for w in summary.get("warnings") or []]
    speed = summary.get("speed_mm_s")
    lost = summary.get("lost_reason")
    if lost or speed is None or (isinstance(speed, float) and math.isnan(speed)):
        return "lost", [str(lost or "no speed")] + flags
    frames, found = summary.get("frames") or 0, summary.get("frames_found") or 0
    if frames and found / frames < MIN_FOUND_SHARE:
        flags.append(f"dot found in {100 * found / frames:.0f} % of frames")
    if not has_track:
        flags.append("no track file")
    flags = list(dict.fromkeys(flags))
    return ("warn" if flags else "ok"), flags


def _read_track(data: bytes | None) -> pd.DataFrame | None:
    if data is None:
        return None
    try:
        track = pd.read_csv(io.BytesIO(data))
    except (OSError, ValueError):
        return None
    if not {"x_mm", "y_mm", "found"} <= set(track.columns):
        return None
    track["found"] = track["found"].astype(str).str.lower().isin(["true", "1", "1.0"])
    return track
