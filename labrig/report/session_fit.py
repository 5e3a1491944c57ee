"""`labrig fit`: fit the effective kappa (and amplitude per volt) to a session and store it as a new analysis.

The fit lives in `analyses/<name>/`: `fit.json` (what was fitted, to what, with which result and provenance)
and `predictions.csv` (the fitted model's curve on the plan's frequencies and a fine grid). Raw data and the
live `speeds.csv` are never touched; fitting again under the same name replaces only that analysis.
"""

from __future__ import annotations

import io
import sys
from collections.abc import Sequence
from concurrent.futures import Executor
from datetime import datetime
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, Field

from labrig.analysis.compare import ComparisonRow, aggregate_repeats, compare_regions, curve_from_model, detect_regions
from labrig.analysis.errors import AnalysisError
from labrig.analysis.fit import FitOptions, FitParam, FitResult, fit_speed_curve, model_speeds_mm_s, steady_speeds_mm_s
from labrig.analysis.model import resonances
from labrig.atomic import read_bytes_nofollow, write_text_atomic
from labrig.errors import SessionError
from labrig.predictions import prediction_table
from labrig.provenance import collect
from labrig.robot import RobotProfile
from labrig.session.manifest import Provenance, utc_now
from labrig.session.store import Session

FIT_FILE = "fit.json"
FIT_PREDICTIONS = "predictions.csv"
FIT_PREFIX = "fit-"


class StoredFit(BaseModel):
    """`analyses/<name>/fit.json`: a fit of the model to one session's measured speeds."""

    name: str
    created_utc: datetime
    session_id: str
    robot_name: str
    command: str
    volts: float
    result: FitResult
    amplitude_per_volt_m: float
    amplitude_per_volt_err_m: float | None
    nominal_amplitude_per_volt_m: float
    resonances_hz: dict[str, float] = Field(description="resonances of the fitted model")
    nominal_resonances_hz: dict[str, float]
    peaks: list[ComparisonRow] = Field(description="measured regions and peaks against the fitted model's")
    provenance: Provenance

    @property
    def label(self) -> str:
        parts = []
        for e in self.result.estimates or []:
            if e.name == "kappa":
                parts.append(f"κ = {e.value:.4g}")
            elif e.name == "amplitude":
                parts.append(f"A = {self.amplitude_per_volt_m * 1e12:.4g} pm/V")
            elif e.name == "damping":
                parts.append(f"ζ = {e.value:.3g}")
            else:
                parts.append(f"{e.name} = {e.value:.3g}")
        text = "fit " + (", ".join(parts) if parts else f"κ = {self.result.kappa:.4g}")
        return text + (" (steady state)" if self.result.curve == "steady" else "")


def curve_label(result: FitResult) -> str:
    """Which model curve a fit (and its residuals) uses, in words for tables."""
    return "steady state" if result.curve == "steady" else "paper's 2-ms transient"


def default_fit_name(params: Sequence[str], freq_range: tuple[float, float] | None, steady: bool = False) -> str:
    """`fit-kappa`, `fit-kappa-amplitude`, `-steady` for a steady-state fit, `-<lo>k-<hi>k` for a range."""
    name = FIT_PREFIX + "-".join(dict.fromkeys(params)) + ("-steady" if steady else "")
    if freq_range is not None:
        name += f"-{freq_range[0] / 1e3:g}k-{freq_range[1] / 1e3:g}k"
    return name


def session_profile(session: Session) -> RobotProfile:
    """The robot profile the session was recorded with (as stored in its manifest)."""
    return RobotProfile.model_validate(session.manifest.robot)


def fit_session(session: Session | Path | str, params: Sequence[FitParam] = ("kappa",),
                freq_range: tuple[float, float] | None = None, name: str | None = None,
                options: FitOptions | None = None, command: str | None = None, steady: bool = False,
                executor: Executor | None = None) -> StoredFit:
    """Fit the model to the session's measured speeds (within `freq_range` Hz) and store it as an analysis.

    `steady` fits the steady-state curve (`steady_speeds_mm_s`) instead of the paper's 2-ms transient.
    `executor` (e.g. a Dask client's, see labrig.executor) runs the model sweeps the fit evaluates.
    """
    session = session if isinstance(session, Session) else Session.open(Path(session))
    manifest = session.manifest
    profile = session_profile(session)
    speeds = session.speeds()
    if speeds["speed_mm_s"].notna().sum() == 0:
        raise SessionError(f"session {manifest.session_id} has no measured speed yet",
                           "run or resume the sweep (labrig resume SESSION) before fitting")
    curve = aggregate_repeats(speeds)
    if freq_range is not None:
        lo, hi = freq_range
        if not lo < hi:
            raise SessionError(f"--range {lo:g}:{hi:g} Hz is empty", "give LO:HI with LO below HI, e.g. 20k:50k")
        curve = curve.select(lo, hi)
        if curve.freq_hz.size == 0:
            raise SessionError(f"no measured frequency lies in --range {lo / 1e3:g}k:{hi / 1e3:g}k",
                               f"choose a range within {profile_range(session)}")
    name = name or default_fit_name(params, freq_range, steady)
    root = _fit_folder(session, name)
    volts = manifest.plan.volts
    amplitude = profile.amplitude_for(volts)
    predictor = partial(steady_speeds_mm_s if steady else model_speeds_mm_s, executor=executor)
    result = fit_speed_curve(curve, profile.params, amplitude, fit=params, options=options, predict=predictor,
                             curve_kind="steady" if steady else "transient")
    fitted_params = result.params(profile.params)
    table = _fitted_predictions(fitted_params, result.amplitude_m, manifest.plan.frequencies(), freq_range,
                                predictor)
    fitted_regions = detect_regions(curve_from_model(*_plan_rows(table)))
    stored = StoredFit(
        name=name, created_utc=utc_now(), session_id=manifest.session_id, robot_name=manifest.robot_name,
        command=command or " ".join(sys.argv), volts=volts, result=result,
        amplitude_per_volt_m=result.amplitude_m / volts,
        amplitude_per_volt_err_m=None if result.amplitude_err_m is None else result.amplitude_err_m / volts,
        nominal_amplitude_per_volt_m=amplitude / volts,
        resonances_hz=resonances(fitted_params).frequencies_hz(),
        nominal_resonances_hz=resonances(profile.params).frequencies_hz(),
        peaks=compare_regions(detect_regions(curve), fitted_regions), provenance=collect(),
    )
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(root / FIT_PREDICTIONS, table.to_csv(index=False))
    write_text_atomic(root / FIT_FILE, stored.model_dump_json(indent=2))
    return stored


def load_fits(session: Session, skipped: list[str] | None = None) -> list[tuple[StoredFit, pd.DataFrame]]:
    """Every stored fit of the session with its predictions, oldest first; the names of unreadable ones
    (damaged, or written by an incompatible labrig) are appended to `skipped`."""
    found = []
    for path in sorted((session.path / "analyses").glob(f"*/{FIT_FILE}")):
        try:
            root = session.analysis_root(path.parent.name)  # a link or an odd name is skipped like damage
            stored = StoredFit.model_validate_json(read_bytes_nofollow(root / FIT_FILE))
            table = pd.read_csv(io.BytesIO(read_bytes_nofollow(root / FIT_PREDICTIONS)))
        except (OSError, ValueError, SessionError):
            if skipped is not None:
                skipped.append(path.parent.name)
            continue
        found.append((stored, table))
    return sorted(found, key=lambda item: item[0].created_utc)


def _fit_folder(session: Session, name: str) -> Path:
    """`analyses/<name>/`, refusing a folder that holds another kind of analysis (it would be mixed up)."""
    root = session.analysis_root(name)
    foreign = [p.name for p in root.iterdir() if p.name not in (FIT_FILE, FIT_PREDICTIONS)] if root.is_dir() else []
    if foreign:
        raise SessionError(f"analysis {name!r} already exists and is not a fit (it holds {foreign[0]})",
                           "choose another --name for the fit")
    return root


def profile_range(session: Session) -> str:
    plan = session.manifest.plan
    return f"{plan.start_hz / 1e3:g}k:{plan.stop_hz / 1e3:g}k"


def _fitted_predictions(params, amplitude_m: float, plan_freqs: np.ndarray,  # noqa: ANN001
                        freq_range: tuple[float, float] | None, predictor=model_speeds_mm_s) -> pd.DataFrame:  # noqa: ANN001
    """The fitted model on the plan's frequencies and on the fine grid, over the fitted range."""
    lo, hi = (None, None) if freq_range is None else freq_range
    try:
        return prediction_table(lambda freqs: predictor(params, amplitude_m, freqs), plan_freqs, lo, hi)
    except AnalysisError as exc:
        raise AnalysisError(f"the fitted model breaks down ({exc}) — fit over a narrower --range") from None


def _plan_rows(table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    rows = table[table["grid"] == "plan"]
    return rows["freq_hz"].to_numpy(float), rows["speed_mm_s"].to_numpy(float)
