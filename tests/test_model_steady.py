"""Steady state against the paper's 2-ms transient: settles, breaks down, or says it did not settle."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import Drive, RobotParams, steady_state, steady_sweep
from labrig.analysis.model.steady import BLOCK_PERIODS, classify

ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)


def test_80_khz_settles_to_a_speed_other_than_the_transient() -> None:
    """80 kHz is a grazing frequency (the reference's own 2-ms value moves with its tolerance): the settle time,
    a threshold crossing of a slowly modulated response, moves between about 15 and 35 ms with the resolution,
    while the steady speed agrees within 1e-3."""
    state = steady_state(ROBOT_60, Drive.from_hz(1e-8, 80e3))
    assert state.status == "steady" and state.breakdown_at is None
    assert state.speed * 1e3 == pytest.approx(-13.1, abs=0.2)
    assert 5e-3 < state.settled_at < 50e-3
    from labrig.analysis.model.steady import _from_run
    from labrig.analysis.model.sweeps import periods_run

    drive = Drive.from_hz(1e-8, 80e3)
    finer = _from_run(*periods_run(ROBOT_60, drive, 0.1, "signed", 160), drive.period)
    assert finer.status == "steady" and finer.speed == pytest.approx(state.speed, rel=1e-3)
    assert abs(state.transient_speed - state.speed) > 0.5e-3  # the 2-ms value is a different number


def test_35_khz_without_damping_breaks_down() -> None:
    state = steady_state(ROBOT_60, Drive.from_hz(1e-8, 35e3))
    assert state.status == "breakdown" and math.isnan(state.speed)
    assert state.breakdown_at == pytest.approx(18.3e-3, abs=0.3e-3)


def test_35_khz_with_damping_settles() -> None:
    damped = ROBOT_60.model_copy(update={"damping": 1e-5})
    state = steady_state(damped, Drive.from_hz(1e-8, 35e3))
    assert state.status == "steady" and 0 < state.speed < 26.9e-3


def test_classification_of_per_period_speeds() -> None:
    period = 1e-5
    n = 10_000
    settled = np.where(np.arange(n) < 3000, 5e-3 * np.exp(-np.arange(n) / 500.0), 0.0) + 2e-3
    state = classify(settled, period, None, n * period)
    assert state.status == "steady" and state.speed == pytest.approx(2e-3, rel=1e-3)
    assert 0 < state.settled_at < 3000 * period
    drifting = np.linspace(1e-3, 3e-3, n)
    assert classify(drifting, period, None, n * period).status == "unsettled"
    broken = classify(settled[:100], period, 1e-3, n * period)
    assert broken.status == "breakdown" and broken.breakdown_at == 1e-3 and math.isnan(broken.speed)
    # a period-2 response averages out within a block
    alternating = 2e-3 + 1e-3 * (-1.0) ** np.arange(n)
    assert classify(alternating, period, None, n * period).status == "steady"
    assert BLOCK_PERIODS % 2 == 0


def test_steady_sweep_is_the_same_on_any_executor() -> None:
    freqs = [30e3, 50e3, 80e3]
    local = steady_sweep(ROBOT_60, freqs, 1e-8, max_duration=0.02)
    with ThreadPoolExecutor(2) as pool:
        threaded = steady_sweep(ROBOT_60, freqs, 1e-8, max_duration=0.02, executor=pool)
    assert np.array_equal(local.speed, threaded.speed, equal_nan=True)
    assert list(local.status) == list(threaded.status)
    assert set(local.to_frame().columns) >= {"freq_hz", "speed_mm_s", "status", "settled_at_ms"}


def test_too_short_a_run_is_refused() -> None:
    with pytest.raises(AnalysisError, match="drive periods"):
        steady_state(ROBOT_60, Drive.from_hz(1e-8, 10e3), max_duration=2e-3)


@pytest.mark.parametrize(("freq_hz", "duration", "damping"), [(31.37e3, 0.1, 0.0), (35e3, 0.03, 8.98e-6)])
def test_a_run_of_a_whole_number_of_periods_keeps_its_last_period(freq_hz: float, duration: float,
                                                                    damping: float) -> None:
    """0.1 s at 31.37 kHz is 3137.0000000000005 periods by float division: every period, the last included, has a
    finite speed, and the damped 35-kHz run (blocks agreeing to 1e-11) is steady, not "unsettled"."""
    drive = Drive.from_hz(1e-8, freq_hz)
    state = steady_state(ROBOT_60.model_copy(update={"damping": damping}), drive, max_duration=duration)
    assert state.status != "breakdown" and state.period_speeds.size == round(duration * freq_hz)
    assert np.all(np.isfinite(state.period_speeds))
    if damping:
        assert state.status == "steady" and math.isfinite(state.speed)
        assert state.spread < 1e-9


def test_whole_periods_rounds_only_within_its_tolerance() -> None:
    drive = Drive.from_hz(1e-8, 1e3)
    assert drive.whole_periods(0.0105) == 10 and drive.whole_periods(0.0099999999) == 10
    assert drive.whole_periods(0.00999) == 9
