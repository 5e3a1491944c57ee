"""The compiled sweep engine agrees with the event-driven reference integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.analysis.model import RobotParams, simulate, sweep, sweep_details
from labrig.analysis.model.drive import Drive

ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
ROBOT_45 = ROBOT_60.model_copy(update={"theta0": math.pi / 4})
FIGURE = RobotParams(mass=1.0, leg_length=1.0, theta0=math.pi / 3, kappa=100.0, mu_s=0.17, mu_k=0.15)


def _reference(p: RobotParams, freqs: list[float], amplitude: float = 1e-8, normal: str = "signed",
               duration: float = 2e-3) -> np.ndarray:
    return sweep(p, freqs, amplitude, duration, duration / 2, normal=normal, engine="reference")


@pytest.mark.parametrize(("p", "freqs"), [(ROBOT_60, [35.35e3, 80e3]), (ROBOT_45, [24.2e3])],
                         ids=["60deg", "45deg"])
def test_fast_engine_agrees_with_the_reference(p: RobotParams, freqs: list[float]) -> None:
    """The paper's protocol at the forward and backward peaks."""
    reference = _reference(p, freqs)
    fast = sweep(p, freqs, 1e-8)
    assert np.all(np.abs(fast / reference - 1) < 1e-3)


def test_fast_engine_agrees_at_low_and_high_frequency() -> None:
    freqs = [12e3, 97e3]
    reference = _reference(ROBOT_60, freqs, duration=1e-3)
    fast = sweep(ROBOT_60, freqs, 1e-8, 1e-3, 0.5e-3)
    assert np.all(np.abs(fast / reference - 1) < 1e-3)


def test_diagnostics_agree_with_the_reference() -> None:
    freqs = [35.35e3]
    ref = sweep_details(ROBOT_60, freqs, 1e-8, engine="reference")
    fast = sweep_details(ROBOT_60, freqs, 1e-8)
    assert fast.normal_force_min[0] == pytest.approx(ref.normal_force_min[0], rel=0.02)
    assert fast.max_lift[0] == pytest.approx(ref.max_lift[0], rel=0.01)
    assert fast.negative_normal_fraction[0] == pytest.approx(ref.negative_normal_fraction[0], abs=0.02)
    assert fast.first_slip_time[0] == ref.first_slip_time[0] == 0.0


@pytest.mark.slow
def test_more_steps_converge_to_the_reference() -> None:
    """steps_per_cycle counts steps per period of the current regime's own resonance (and its quarter per drive
    period): the worst error over three frequencies falls as steps are added (8th order; at a single frequency the
    coarse errors need not be monotone), and the default is within 1e-5 (about 2e-6 here)."""
    freqs = [30e3, 50e3, 70e3]
    reference = _reference(ROBOT_60, freqs, duration=1e-3)
    errors = [np.max(np.abs(sweep(ROBOT_60, freqs, 1e-8, 1e-3, 0.5e-3, steps_per_cycle=m) / reference - 1))
              for m in (6, 8, 12, 24)]
    assert errors[0] > errors[1] > errors[2] > errors[3]
    assert np.max(np.abs(sweep(ROBOT_60, freqs, 1e-8, 1e-3, 0.5e-3) / reference - 1)) < 1e-5


@pytest.mark.parametrize("omega", [10.0, 30.0])
def test_fast_engine_reproduces_the_papers_examples(omega: float) -> None:
    """Drive -A cos(omega t) over 20 s, speed over the last 10 s, in both engines."""
    freq = [omega / (2 * math.pi)]
    fast = sweep_details(FIGURE, freq, 0.01, duration=20.0, window=10.0, sign=-1)
    reference = simulate(FIGURE, Drive(0.01, omega, sign=-1), 20.0)
    assert fast.speed[0] == pytest.approx(reference.mean_speed((10.0, 20.0)), rel=1e-4)
    assert fast.first_slip_time[0] == pytest.approx(reference.first_slip_time, abs=1e-6)


def test_fast_engine_with_damping_and_abs_normal_agrees() -> None:
    damped = ROBOT_60.model_copy(update={"damping": 2e-6})
    freqs = [40e3]
    for p, normal in ((damped, "signed"), (ROBOT_60, "abs")):
        reference = _reference(p, freqs, normal=normal, duration=1e-3)
        fast = sweep(p, freqs, 1e-8, 1e-3, 0.5e-3, normal=normal, steps_per_cycle=32)
        assert fast[0] == pytest.approx(reference[0], rel=1e-3)


def test_breakdown_is_flagged_not_raised() -> None:
    p = FIGURE.model_copy(update={"mu_s": 0.0, "mu_k": 0.11})
    result = sweep_details(p, [18.0 / (2 * math.pi)], 0.0075, duration=20.0, window=10.0, sign=-1)
    assert np.isnan(result.speed[0])
    assert result.status[0] == 1


@pytest.mark.parametrize("normal", ["signed", "abs"])
@pytest.mark.parametrize(("p", "freqs"), [(ROBOT_60, [15e3, 35e3, 79e3]), (ROBOT_45, [15e3, 24e3, 79e3])],
                         ids=["60deg", "45deg"])
@pytest.mark.slow
def test_default_engine_is_converged_on_a_fixed_sample(p: RobotParams, freqs: list[float], normal: str) -> None:
    """Issue 10: the default fast engine within 1e-3 of the reference at every sampled frequency."""
    reference = _reference(p, freqs, normal=normal)
    fast = sweep(p, freqs, 1e-8, normal=normal)
    assert np.all(np.abs(fast / reference - 1) < 1e-3), (fast, reference)


def test_sweeps_are_bit_identical_on_any_executor() -> None:
    from concurrent.futures import ThreadPoolExecutor

    freqs = np.linspace(20e3, 90e3, 37)
    local = sweep_details(ROBOT_60, freqs, 1e-8, processes=1)
    with ThreadPoolExecutor(3) as pool:
        threaded = sweep_details(ROBOT_60, freqs, 1e-8, executor=pool)
    assert np.array_equal(local.speed, threaded.speed) and np.array_equal(local.status, threaded.status)


def test_grazing_points_get_a_status() -> None:
    """60deg at 77 kHz: the reference's own value moves with its tolerance; the check marks it."""
    result = sweep_details(ROBOT_60, [35e3, 77e3], 1e-8, check_grazing=True)
    assert result.status[0] == 0 and result.status[1] == 3
    assert list(result.to_frame()["status"]) == ["ok", "grazing"]


def test_a_breakdown_reports_nan_not_a_huge_force() -> None:
    result = sweep_details(ROBOT_60, [35e3], 1e-8, duration=30e-3, window=1e-3)
    # the leg nears vertical at 18.3 ms: the engine stops there (breakdown, or the switching chatter before it)
    assert result.status[0] in (1, 2) and math.isnan(result.speed[0]) and math.isnan(result.normal_force_min[0])
