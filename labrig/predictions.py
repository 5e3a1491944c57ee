"""Model prediction tables (`predictions.csv`): the one place that lays out the plan's frequencies and the fine
grid beside them, for the nominal model of a sweep and for every fitted model alike."""

from __future__ import annotations

from collections.abc import Callable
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
