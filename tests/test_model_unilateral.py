"""The unilateral law: lift-off, an exact flight phase and an impulse-free touchdown."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.analysis.model import STEPS_PER_CYCLE, Drive, RobotParams, steady_state, sweep, sweep_details
from labrig.analysis.model.fast import run_constants
from labrig.analysis.model.fast_flight import _fly, _leg
from labrig.analysis.model.fast_laws import LAW_UNILATERAL
from labrig.analysis.model.sweeps import _base_constants

ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)


def test_unilateral_is_signed_while_the_normal_force_stays_positive() -> None:
    freqs = [9e3, 10e3]
    amplitude = 1e-9  # slips (A omega² is close to g), but N > 0 throughout
    steps = STEPS_PER_CYCLE["unilateral"]  # the laws' defaults differ; at equal resolution the runs are the same
    signed = sweep_details(ROBOT_60, freqs, amplitude, steps_per_cycle=steps)
    assert np.all(signed.negative_normal_fraction == 0) and np.all(signed.normal_force_min > 0)
    assert np.all(np.abs(signed.speed) > 0) and np.all(np.isfinite(signed.first_slip_time))
    unilateral = sweep_details(ROBOT_60, freqs, amplitude, normal="unilateral")
    assert np.array_equal(unilateral.speed, signed.speed)
    assert np.allclose(sweep(ROBOT_60, freqs, amplitude), signed.speed, rtol=1e-6, atol=0.0)


def test_lift_off_changes_the_papers_peak() -> None:
    signed = sweep(ROBOT_60, [35e3], 1e-8)[0]
    lifted = sweep_details(ROBOT_60, [35e3], 1e-8, normal="unilateral")
    assert lifted.status[0] == 0 and lifted.normal_force_min[0] >= -1e-6 * ROBOT_60.mass * 9.8
    assert abs(lifted.speed[0]) < 0.5 * abs(signed)


def test_unilateral_converges_with_resolution() -> None:
    """Event and touchdown times carry the integrator's accuracy: more steps converge on the same speed.

    At 30 kHz the lift-off sequence is sensitive (error not monotonic in the steps): the default resolution (32
    steps per regime period for this law) is held to 5e-3 there, 160 steps to 1e-3; the other frequencies to 1e-4."""
    freqs = [30e3, 50e3, 80e3]
    coarse = sweep(ROBOT_60, freqs, 1e-8, normal="unilateral")
    double = sweep(ROBOT_60, freqs, 1e-8, normal="unilateral", steps_per_cycle=160)
    fine = sweep(ROBOT_60, freqs, 1e-8, normal="unilateral", steps_per_cycle=512)
    assert np.all(np.abs(double / fine - 1) < 1e-3)
    assert abs(coarse[0] / fine[0] - 1) < 5e-3 and np.all(np.abs(coarse[1:] / fine[1:] - 1) < 1e-4)


def test_flight_obeys_free_fall_and_keeps_the_energy_books() -> None:
    """In flight y'' = -G(t); the mass's energy changes only by the work of the drive's inertial force."""
    C = run_constants(_base_constants(ROBOT_60, "unilateral"), 1e-8, 2 * math.pi * 35e3, 1.0, 0.0)
    tl, yd, g = 3.3e-6, 4e-4, 9.8
    drive = Drive.from_hz(1e-8, 35e3)
    taus = np.linspace(0.0, 8e-6, 801)
    y = np.array([_fly(tl, tau, yd, C)[0] for tau in taus])
    v = np.array([_fly(tl, tau, yd, C)[1] for tau in taus])
    assert np.allclose(np.gradient(y, taus)[1:-1], v[1:-1], rtol=0, atol=1e-5 * abs(yd))
    accel = np.gradient(v, taus)
    assert np.allclose(accel[2:-2], -drive.gravity(g, tl + taus)[2:-2], rtol=1e-3)
    # energy per unit mass: 0.5 v² + g y; the inertial force -eta'' does work -eta'' v dt
    energy = 0.5 * v**2 + g * y
    work = np.concatenate([[0.0], np.cumsum(0.5 * (taus[1:] - taus[:-1]) * (
        (-drive.eta_ddot(tl + taus[1:]) * v[1:]) + (-drive.eta_ddot(tl + taus[:-1]) * v[:-1])))])
    assert np.max(np.abs(work)) > 1e-8  # the drive does real work in flight
    assert np.allclose(energy - energy[0], work, rtol=0, atol=1e-5 * np.max(np.abs(work)))


def test_the_unloaded_leg_relaxes_to_its_rest_angle() -> None:
    damped = ROBOT_60.model_copy(update={"damping": 1e-5})
    C = run_constants(_base_constants(damped, "unilateral"), 1e-8, 2 * math.pi * 35e3, 1.0, 0.0)
    phi_rest = -C[3]  # theta0 - theta_bar
    phi, w = _leg(phi_rest + 1e-6, 1e-6, C)
    rate = damped.kappa / damped.damping
    assert phi - phi_rest == pytest.approx(1e-6 * math.exp(-rate * 1e-6), rel=1e-9)
    assert w == pytest.approx(-rate * (phi - phi_rest), rel=1e-9)
    assert _leg(phi_rest + 1e-6, 1e-6, run_constants(_base_constants(ROBOT_60, "unilateral"), 1e-8, 1e5, 1.0,
                                                     0.0)) == (phi_rest + 1e-6, 0.0)
    assert C[13] == LAW_UNILATERAL


def test_unilateral_steady_state_runs() -> None:
    state = steady_state(ROBOT_60, Drive.from_hz(1e-8, 35e3), normal="unilateral", max_duration=0.02)
    assert state.status in ("steady", "unsettled") and state.breakdown_at is None


@pytest.mark.slow
def test_reference_and_fast_engine_agree_on_lift_off_and_touchdown() -> None:
    """Two independent implementations of the flight (closed form in both, located events in the reference)."""
    from labrig.analysis.model import Regime, simulate

    freqs = [20e3, 80e3]
    fast = sweep(ROBOT_60, freqs, 1e-8, normal="unilateral")
    reference = sweep(ROBOT_60, freqs, 1e-8, normal="unilateral", engine="reference")
    assert np.all(np.abs(fast / reference - 1) < 1e-5), (fast, reference)
    run = simulate(ROBOT_60, Drive.from_hz(1e-8, 80e3), 0.3e-3, normal="unilateral")
    flying = run.regime == Regime.FLIGHT
    assert flying.any() and np.all(run.normal_force[flying] == 0.0)
    assert run.diagnostics.normal_force_min > -1e-9 * ROBOT_60.mass * 9.8 * 100
    # touchdown is impulse-free: the body's velocity is continuous across every flight's end
    ends = [e.t for e in run.events if e.before == Regime.FLIGHT]
    assert ends
    for t in ends:
        before, after = run.x_at(np.array([t - 1e-10, t + 1e-10]))
        assert abs(after - before) < 1e-12
