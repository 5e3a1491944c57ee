"""A session's summary as data: progress and the measured forward/backward peaks with their standard errors.

Shared by `labrig sessions show` (table and `--json`), the report and the live page, so they state one result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from labrig.analysis.errors import AnalysisError
from labrig.analysis.peaks import PeakEstimate, PeakSet, find_peaks, peaks_summary
from labrig.session.store import Session

if TYPE_CHECKING:
    import pandas as pd

    from labrig.analysis.compare import SpeedCurve


@dataclass(frozen=True)
class MeasuredPeaks:
    """The peaks of a speed table and what their ± are (None without analysed speeds)."""

    peaks: PeakSet
    se_kind: str | None
    repeats: int


def measured_peaks(speeds: pd.DataFrame) -> MeasuredPeaks:
    """Forward and backward peaks of a `speeds.csv` table (any grid; repeats aggregated per frequency)."""
    curve = speed_curve(speeds)
    if curve is None or not curve.valid.any():
        return MeasuredPeaks(PeakSet(), None, 0)
    return MeasuredPeaks(find_peaks(curve), curve.sem_kind, curve.repeats)


def speed_curve(speeds: pd.DataFrame) -> SpeedCurve | None:
    """The table's repeats aggregated per frequency, or None when nothing is analysed yet."""
    from labrig.analysis.compare import aggregate_repeats

    if speeds.empty:
        return None
    try:
        return aggregate_repeats(speeds)
    except AnalysisError:
        return None


def planned_steps(session: Session) -> int:
    """Steps the session's plan holds (for an adaptive plan: those decided so far)."""
    return session.manifest.plan.n_steps


def session_summary(session: Session) -> dict[str, Any]:
    """What `labrig sessions show --json` prints: identity, status, progress and the two peaks (null if none)."""
    manifest = session.manifest
    speeds = session.speeds()
    found = measured_peaks(speeds)
    with_speed = int(speeds["speed_mm_s"].notna().sum()) if len(speeds) else 0
    return {
        "session_id": manifest.session_id, "status": manifest.status, "status_detail": manifest.status_detail,
        "robot": manifest.robot_name, "bench": manifest.bench.name, "simulated": manifest.bench.is_simulated,
        "plan": manifest.plan.model_dump(mode="json"),
        "steps": len(session.steps()), "planned_steps": planned_steps(session),
        "analysed_steps": len(speeds), "steps_with_speed": with_speed, "repeats_analysed": found.repeats,
        **peaks_summary(found.peaks), "peak_se_kind": found.se_kind,
    }


def describe_peak(peak: PeakEstimate | None) -> str:
    """One line for a table: `+27.46 ± 0.31 mm/s at 30.973 ± 0.012 kHz (lorentzian, 5 points)`."""
    if peak is None:
        return "none (no significant motion this way)"
    return (f"{peak.speed_mm_s:+.2f} ± {peak.speed_se_mm_s:.2f} mm/s at {peak.freq_hz / 1e3:.3f} ± "
            f"{peak.freq_se_hz / 1e3:.3f} kHz ({peak.method}, {peak.n_points} point{'s' * (peak.n_points != 1)}, "
            f"spacing {peak.spacing_hz / 1e3:g} kHz)")


__all__ = ["MeasuredPeaks", "describe_peak", "measured_peaks", "planned_steps", "session_summary", "speed_curve"]
