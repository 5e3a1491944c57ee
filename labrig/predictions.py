"""The nominal model's predicted speeds for a plan, stored beside the measurements."""

from __future__ import annotations

import numpy as np
import pandas as pd

from labrig.plan import SweepPlan
from labrig.robot import RobotProfile

#: Spacing of the fine prediction grid stored beside the plan's own frequencies.
FINE_GRID_HZ = 100.0


def predictions_table(profile: RobotProfile, plan: SweepPlan, progress=None) -> pd.DataFrame:
    """The nominal model's speed at the plan's frequencies and on a fine grid over the same range."""
    from labrig.analysis.model import sweep

    amplitude = profile.amplitude_for(plan.volts)
    plan_freqs = plan.frequencies()
    fine = np.arange(plan.start_hz, plan.stop_hz + FINE_GRID_HZ / 2, FINE_GRID_HZ)
    speeds = sweep(profile.params, np.concatenate([plan_freqs, fine]), amplitude, progress=progress) * 1e3
    return pd.DataFrame({
        "freq_hz": np.concatenate([plan_freqs, fine]),
        "speed_mm_s": speeds,
        "grid": ["plan"] * len(plan_freqs) + ["fine"] * len(fine),
    })
