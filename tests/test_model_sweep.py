"""Sweeps with the paper's protocol: API, validation, progress, processes and the paper's findings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import RobotParams, SweepResult, resonances, speed_bound, sweep, sweep_details

ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
ROBOT_45 = ROBOT_60.model_copy(update={"theta0": math.pi / 4})
GRID = np.arange(10e3, 100e3 + 1, 1e3)


@pytest.fixture(scope="module")
def grid_60() -> SweepResult:
    return sweep_details(ROBOT_60, GRID, 1e-8)


def test_sixty_degree_robot_has_a_forward_peak_below_f_y_and_a_backward_band(grid_60: SweepResult) -> None:
    speed = grid_60.speed
    assert GRID[np.argmax(speed)] == 35e3
    assert speed.max() > 0.02  # m/s: ~27 mm/s at 35 kHz
    assert GRID[np.argmax(speed)] < resonances(ROBOT_60).f_y
    assert 70e3 <= GRID[np.argmin(speed)] <= 81e3
    assert speed.min() < -0.01
    assert abs(speed.min()) < speed.max()


def test_forty_five_degree_robot_peaks_lower_and_weaker(grid_60: SweepResult) -> None:
    speed_45 = sweep(ROBOT_45, GRID, 1e-8)
    assert GRID[np.argmax(speed_45)] == 24e3
    assert speed_45.max() < grid_60.speed.max()


def test_speed_never_exceeds_the_bound(grid_60: SweepResult) -> None:
    bound = np.array([speed_bound(ROBOT_60, 2 * math.pi * f) for f in GRID])
    assert np.all(np.abs(grid_60.speed) <= bound)


def test_stated_kappa_gives_forward_motion_only() -> None:
    """With the paper's stated kappa = 0.1 all resonances lie below 10 kHz: no peak, never backward."""
    speed = sweep(ROBOT_60.model_copy(update={"kappa": 0.1}), GRID[::5], 1e-8)
    assert np.all(speed > 0.0)


def test_tiny_drive_never_slips() -> None:
    result = sweep_details(ROBOT_60, [20e3, 60e3], 1e-13)
    assert np.all(np.isnan(result.first_slip_time))
    assert np.all(result.normal_force_min > 0.0)
    assert np.all(np.abs(result.speed) < 1e-9)


def test_diagnostics_and_table(grid_60: SweepResult) -> None:
    assert np.all(grid_60.status == 0)
    assert np.all(grid_60.normal_force_min < 0.0)  # the paper's bilateral contact: N < 0 at every frequency
    frame = grid_60.to_frame()
    assert list(frame.columns)[:2] == ["freq_hz", "speed_mm_s"]
    assert frame["speed_mm_s"].to_numpy() == pytest.approx(grid_60.speed * 1e3)
    assert set(frame["status"]) == {"ok"}


def test_progress_reports_frequencies_done_chunk_by_chunk() -> None:
    seen: list[int] = []
    freqs = np.linspace(20e3, 30e3, 2100)
    chunked = sweep(ROBOT_60, freqs, 1e-8, duration=2e-4, window=1e-4, progress=seen.append, processes=1)
    assert seen == sorted(seen) and seen[-1] == freqs.size and len(seen) >= 2
    one_by_one = [sweep(ROBOT_60, [f], 1e-8, duration=2e-4, window=1e-4)[0] for f in freqs[::300]]
    assert np.array_equal(chunked[::300], one_by_one)


@pytest.mark.slow
def test_worker_processes_give_the_same_speeds() -> None:
    freqs = np.array([15e3, 35e3, 61e3, 95e3])
    seen: list[int] = []
    here = sweep(ROBOT_60, freqs, 1e-8, duration=5e-4, window=2e-4, processes=1)
    pooled = sweep(ROBOT_60, freqs, 1e-8, duration=5e-4, window=2e-4, processes=2, progress=seen.append)
    assert np.array_equal(here, pooled)
    assert sorted(seen) == seen and seen[-1] == freqs.size


def test_window_changes_the_measure() -> None:
    full = sweep(ROBOT_60, [35e3], 1e-8, window=2e-3)[0]
    last = sweep(ROBOT_60, [35e3], 1e-8, window=1e-3)[0]
    assert last > full > 0.0  # the 2-ms speed is still growing: a transient, not a steady state


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(freqs_hz=[-1.0]), "frequencies"),
    (dict(freqs_hz=[float("nan")]), "frequencies"),
    (dict(amplitude=-1e-8), "amplitude"),
    (dict(duration=0.0), "duration"),
    (dict(window=3e-3), "window"),
    (dict(normal="both"), "normal-force mode"),
    (dict(engine="gpu"), "engine"),
    (dict(processes=0), "processes"),
    (dict(steps_per_cycle=2), "steps_per_cycle"),
])
def test_bad_protocols_raise_one_line_errors(kwargs: dict, message: str) -> None:
    args = dict(freqs_hz=[30e3], amplitude=1e-8) | kwargs
    with pytest.raises(AnalysisError, match=message) as info:
        sweep(ROBOT_60, **args)
    assert "\n" not in str(info.value) and " — " in str(info.value)
