"""Model prediction tables (`predictions.csv`): the one place that lays out the plan's frequencies and the fine
grid beside them, for the nominal model of a sweep and for every fitted model alike."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from labrig.plan import SweepPlan
    from labrig.robot import RobotProfile

#: Spacing of the fine prediction grid stored beside the plan's own frequencies (nominal and fitted alike).
FINE_GRID_HZ = 100.0


def prediction_grid(plan_freqs: np.ndarray, lo_hz: float | None = None,
                    hi_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The plan's frequencies within [lo_hz, hi_hz] (default: the plan's span) and the fine grid over it."""
    plan_freqs = np.asarray(plan_freqs, dtype=float)
    lo = float(plan_freqs[0]) if lo_hz is None else lo_hz
    hi = float(plan_freqs[-1]) if hi_hz is None else hi_hz
    plan = plan_freqs[(plan_freqs >= lo - 1e-9) & (plan_freqs <= hi + 1e-9)]
    return plan, np.arange(lo, hi + FINE_GRID_HZ / 2, FINE_GRID_HZ)


def prediction_table(speeds_mm_s: Callable[[np.ndarray], np.ndarray], plan_freqs: np.ndarray,
                     lo_hz: float | None = None, hi_hz: float | None = None) -> pd.DataFrame:
    """`freq_hz, speed_mm_s, grid` rows ("plan" then "fine") of a model given as frequencies → mm/s."""
    plan, fine = prediction_grid(plan_freqs, lo_hz, hi_hz)
    freqs = np.concatenate([plan, fine])
    return pd.DataFrame({"freq_hz": freqs, "speed_mm_s": speeds_mm_s(freqs),
                         "grid": ["plan"] * plan.size + ["fine"] * fine.size})


def predictions_table(profile: RobotProfile, plan: SweepPlan, progress=None) -> pd.DataFrame:  # noqa: ANN001
    """The nominal model's speed at the plan's frequencies and on the fine grid over the same range."""
    from labrig.analysis.model import sweep

    amplitude = profile.amplitude_for(plan.volts)
    return prediction_table(lambda freqs: sweep(profile.params, freqs, amplitude, progress=progress) * 1e3,
                            plan.frequencies())


#: The session's steady-state prediction of the nominal model (derived, opt-in: `labrig report --steady`).
STEADY_PREDICTIONS = "predictions-steady.csv"
#: Longest run per frequency of the stored steady-state prediction (as `labrig predict --steady`).
STEADY_MAX_DURATION_S = 0.1


def steady_predictions_table(profile: RobotProfile, plan: SweepPlan, executor=None,  # noqa: ANN001
                             progress=None) -> pd.DataFrame:  # noqa: ANN001
    """The nominal model's steady-state speed (NaN unless steady) and status at the plan's and the fine grid's
    frequencies: `freq_hz, speed_mm_s, grid, status`, the layout of `predictions.csv` plus the status."""
    from labrig.analysis.model import steady_sweep

    statuses: list[str] = []

    def speeds(freqs: np.ndarray) -> np.ndarray:
        result = steady_sweep(profile.params, freqs, profile.amplitude_for(plan.volts),
                              max_duration=STEADY_MAX_DURATION_S, progress=progress, executor=executor)
        statuses.extend(str(s) for s in result.status)
        return result.speed * 1e3

    table = prediction_table(speeds, plan.frequencies())
    table["status"] = statuses
    return table


def write_steady_predictions(folder: Path, table: pd.DataFrame) -> Path:
    """Store the steady-state prediction table in the session folder (a derived file; raw data untouched)."""
    from labrig.atomic import write_text_atomic

    path = folder / STEADY_PREDICTIONS
    write_text_atomic(path, table.to_csv(index=False))
    return path


def read_steady_predictions(folder: Path) -> pd.DataFrame | None:
    """The stored steady-state prediction of the session in `folder`, or None when none was computed.

    A damaged or foreign table is a one-line `SessionError`, like the session's other derived tables.
    """
    from labrig.atomic import read_bytes_nofollow
    from labrig.errors import SessionError

    path = folder / STEADY_PREDICTIONS
    if not path.exists() and not path.is_symlink():
        return None
    try:
        table = pd.read_csv(io.BytesIO(read_bytes_nofollow(path)))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise SessionError(f"{path} is damaged ({type(exc).__name__})",
                           "run labrig report SESSION --steady to compute it again") from None
    if not {"freq_hz", "speed_mm_s", "grid"} <= set(table.columns):
        raise SessionError(f"{path} lacks the freq_hz, speed_mm_s and grid columns",
                           "run labrig report SESSION --steady to compute it again")
    return table
