"""Steady state of the model: run long with the fast engine and tell settled, broken-down and unsettled apart.

The paper's speed is a 2-ms transient from rest. Here the body x is recorded at every drive period for up to
`max_duration`; the per-period mean speeds v_k = (x_{k+1} - x_k) / T then show whether the motion settles.

Criterion ("steady"): with v the mean per-period speed over the last half of the run, the run is steady when
the means over its third and its fourth quarter agree within tol = STEADY_RTOL |v| + STEADY_ATOL (2 % + 1 um/s),
so a drift or a transient longer than the run is not called steady, while periodic and slowly modulated
responses (e.g. 60deg at 80 kHz, or a 3-ms pattern at 20 kHz) are. The speed is then averaged over blocks of
whole periods lasting at least BLOCK_SECONDS (1 ms) and BLOCK_PERIODS (12): `spread` is the largest deviation of
a block of the last half from v, and `settled_at` is the start of the first block from which on every block lies
within spread + tol of v; the speed is the mean from there to the end. A breakdown (leg angle leaves (0, 90) deg,
or chattering) gives status "breakdown" with its time; anything else is "unsettled". The speed is NaN unless
steady.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.params import RobotParams

#: Fewest periods per block of the steadiness test (divisible by 1, 2, 3, 4 and 6) and shortest block (s).
BLOCK_PERIODS = 12
BLOCK_SECONDS = 1e-3
#: Relative and absolute (m/s) tolerance of the steadiness test.
STEADY_RTOL = 2e-2
STEADY_ATOL = 1e-6
#: Fewest blocks the last half of a run must hold for the test to mean anything.
MIN_BLOCKS = 4
STEADY_STATUSES = ("steady", "breakdown", "unsettled")


@dataclass(frozen=True)
class SteadyState:
    """Long-run speed of one drive: status, speed (m/s, NaN unless steady), when it settled or broke down."""

    status: str
    speed: float
    settled_at: float  # s; NaN unless steady
    breakdown_at: float | None  # s; None unless the model broke down
    period_speeds: np.ndarray = field(repr=False)  # m/s, one per completed drive period
    period: float  # s
    duration: float  # s integrated
    spread: float = math.nan  # m/s: largest deviation of a block of the last half from the speed

    @property
    def transient_speed(self) -> float:
        """Mean speed over the paper's window (the second of the first 2 ms), for comparison."""
        n = int(round(1e-3 / self.period))
        if self.period_speeds.size < 2 * n or n < 1:
            return math.nan
        return float(np.mean(self.period_speeds[n:2 * n]))


def classify(period_speeds: np.ndarray, period: float, broken_at: float | None,
             duration: float) -> SteadyState:
    """Apply the steadiness criterion (module docstring) to per-period speeds."""
    v = np.asarray(period_speeds, dtype=float)
    if broken_at is not None:
        return SteadyState("breakdown", math.nan, math.nan, broken_at, v, period, duration)
    size = block_periods(period)
    n_blocks = v.size // size
    half = n_blocks // 2
    if half < MIN_BLOCKS or not np.all(np.isfinite(v)):
        return SteadyState("unsettled", math.nan, math.nan, None, v, period, duration)
    blocks = v[: n_blocks * size].reshape(n_blocks, size).mean(axis=1)
    last = blocks[n_blocks - half:]
    final = float(last.mean())
    tol = STEADY_RTOL * abs(final) + STEADY_ATOL
    quarter = half // 2
    if abs(float(last[:quarter].mean()) - float(last[quarter:].mean())) > tol:
        return SteadyState("unsettled", math.nan, math.nan, None, v, period, duration)
    spread = float(np.max(np.abs(last - final)))
    outside = np.flatnonzero(np.abs(blocks - final) > spread + tol)
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    speed = float(v[first * size: n_blocks * size].mean())
    return SteadyState("steady", speed, first * size * period, None, v, period, duration, spread)


def block_periods(period: float) -> int:
    """Periods per block: whole periods lasting at least BLOCK_SECONDS and at least BLOCK_PERIODS."""
    return max(BLOCK_PERIODS, int(math.ceil(BLOCK_SECONDS / period - 1e-9)))


def _check(max_duration: float, drive: Drive) -> None:
    if not (math.isfinite(max_duration) and max_duration > 0.0):
        raise AnalysisError(f"max_duration {max_duration!r} s is not positive — give a run length above 0")
    periods = drive.whole_periods(max_duration)
    least = 2 * MIN_BLOCKS * block_periods(drive.period)
    if periods < least:
        raise AnalysisError(f"max_duration {max_duration:g} s holds only {periods:.0f} drive periods — give at "
                            f"least {least} periods ({least * drive.period * 1e3:.3g} ms) for the steadiness test")
    if periods > 5e6:
        raise AnalysisError(f"max_duration {max_duration:g} s is {periods:.3g} drive periods — give at most 5e6")


def steady_state(p: RobotParams, drive: Drive, *, max_duration: float = 0.1, normal: str = "signed",
                 steps_per_cycle: int | None = None) -> SteadyState:
    """Run the fast engine from rest for `max_duration` s and classify the per-period speeds (see module)."""
    from labrig.analysis.model.sweeps import periods_run

    _check(max_duration, drive)
    x, reached, status = periods_run(p, drive, max_duration, normal, steps_per_cycle)
    return _from_run(x, reached, status, drive.period)


def _from_run(x: np.ndarray, reached: float, status: int, period: float) -> SteadyState:
    """Classify a `periods_run`: x holds the body x at every whole period of the run (its last is the run's end)."""
    duration = (x.size - 1) * period
    speeds = np.diff(x) / period
    broken = None if status == 0 else float(reached)
    if broken is not None:
        speeds = speeds[: max(0, int(reached / period))]
    return classify(speeds, period, broken, duration)
