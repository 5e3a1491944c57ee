"""The paper's speed-vs-frequency results with labrig's model: the theoretical sweep and the measured peaks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labrig.analysis.model import RobotParams, resonances, sweep_details
from labrig.paper.findings import Findings
from labrig.robot import RobotProfile, load_robot

#: Grid for locating peaks (Hz): fine enough for ±1 kHz claims, coarse enough for a page built in seconds.
PEAK_GRID_HZ = 250.0


@dataclass(frozen=True)
class SweepFeatures:
    """Where a speed curve peaks forward and backward, and how strongly (mm/s)."""

    freq_hz: np.ndarray
    speed_mm_s: np.ndarray
    forward_peak_hz: float
    forward_peak_mm_s: float
    backward_peak_hz: float
    backward_peak_mm_s: float
    max_lift_m: float

    @property
    def ratio(self) -> float:
        """Forward peak speed over the backward peak's magnitude (inf when it never goes backward)."""
        return self.forward_peak_mm_s / -self.backward_peak_mm_s if self.backward_peak_mm_s < 0 else math.inf


def features(freq_hz: np.ndarray, speed_mm_s: np.ndarray, max_lift_m: float = math.nan,
             split_hz: float | None = None) -> SweepFeatures:
    """Forward peak (largest speed) and backward peak (most negative speed above `split_hz`, default the
    forward peak) of one curve; NaN speeds (model breakdown) are ignored."""
    finite = np.isfinite(speed_mm_s)
    f, v = freq_hz[finite], speed_mm_s[finite]
    i = int(np.argmax(v))
    above = f > (split_hz if split_hz is not None else f[i])
    if above.any() and v[above].min() < 0:
        j = int(np.flatnonzero(above)[np.argmin(v[above])])
        back_hz, back = float(f[j]), float(v[j])
    else:
        back_hz, back = math.nan, 0.0
    return SweepFeatures(freq_hz, speed_mm_s, float(f[i]), float(v[i]), back_hz, back, max_lift_m)


def model_features(p: RobotParams, amplitude_m: float, start_hz: float = 10e3, stop_hz: float = 100e3,
                   step_hz: float = PEAK_GRID_HZ) -> SweepFeatures:
    """The paper's 2-ms protocol swept over [start, stop] for one robot."""
    freqs = np.arange(start_hz, stop_hz + step_hz / 2, step_hz)
    result = sweep_details(p, freqs, amplitude_m)
    lift = float(np.nanmax(result.max_lift)) if np.isfinite(result.max_lift).any() else math.nan
    return features(freqs, result.speed * 1e3, lift)


def stated_kappa_features(f: Findings, name: str) -> tuple[SweepFeatures, dict[str, float]]:
    """The sweep and resonances with the paper's stated kappa = 0.1 N m/rad (everything else as the profile)."""
    prof = load_robot(name)
    p = prof.params.model_copy(update={"kappa": f.sweep.stated_kappa})
    return model_features(p, f.sweep.amplitude, step_hz=1e3), resonances(p).frequencies_hz()


def effective_kappa(prof: RobotProfile, target_hz: float, amplitude_m: float, iterations: int = 3) -> float:
    """The kappa whose 2-ms forward peak sits at `target_hz` (a fit of the peak position).

    Frequencies of the stiff-leg model scale as sqrt(kappa), so each step rescales kappa by the squared ratio
    of target to peak, the peak located on a 100 Hz grid within ±4 kHz of the target.
    """
    p = prof.params
    kappa = p.kappa
    start, stop = 10e3, 100e3
    for _ in range(iterations):
        trial = p.model_copy(update={"kappa": kappa})
        found = model_features(trial, amplitude_m, start, stop, step_hz=PEAK_GRID_HZ if start == 10e3 else 100.0)
        if abs(found.forward_peak_hz - target_hz) < 50.0:
            break
        kappa *= (target_hz / found.forward_peak_hz) ** 2
        start, stop = max(target_hz - 4e3, 1e3), target_hz + 4e3
    return float(kappa)
