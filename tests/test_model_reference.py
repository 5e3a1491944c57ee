"""The event-driven reference integrator: the paper's examples, physical consistency and breakdown."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import Drive, Regime, RobotParams, SimulationResult, simulate, speed_bound

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("model_reference")

FIGURE = RobotParams(mass=1.0, leg_length=1.0, theta0=math.pi / 3, kappa=100.0, mu_s=0.17, mu_k=0.15)
ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)


@pytest.fixture(scope="module")
def backward_run() -> SimulationResult:
    """Fig. backward_forwrad (a): eta = -A cos 10t."""
    return simulate(FIGURE, Drive(0.01, 10.0, sign=-1), 20.0)


@pytest.fixture(scope="module")
def forward_run() -> SimulationResult:
    """Fig. backward_forwrad (b): eta = -A cos 30t."""
    return simulate(FIGURE, Drive(0.01, 30.0, sign=-1), 20.0)


def test_paper_example_at_10_rad_s_moves_backward_after_sticking(backward_run: SimulationResult) -> None:
    assert backward_run.mean_speed((10.0, 20.0)) < 0.0
    assert backward_run.first_slip_time is not None and backward_run.first_slip_time > 0.0
    assert backward_run.regime[0] == Regime.STICK


def test_paper_example_at_30_rad_s_slips_at_once_and_moves_forward(forward_run: SimulationResult) -> None:
    assert forward_run.mean_speed((10.0, 20.0)) > 0.0
    assert forward_run.first_slip_time == 0.0
    assert forward_run.regime[0] != Regime.STICK


def test_speed_never_exceeds_the_bound(backward_run: SimulationResult, forward_run: SimulationResult) -> None:
    for run in (backward_run, forward_run):
        assert abs(run.mean_speed((10.0, 20.0))) <= speed_bound(FIGURE, run.drive.omega)
        assert abs(run.tip_mean_speed((10.0, 20.0))) <= speed_bound(FIGURE, run.drive.omega)


def test_stick_keeps_the_tip_fixed_within_the_static_limit(forward_run: SimulationResult) -> None:
    run = forward_run
    stick = run.regime == Regime.STICK
    assert stick.any() and (~stick).any()
    # Between two switches the tip does not move while sticking.
    boundaries = np.flatnonzero(np.diff(run.regime.astype(int)) != 0)
    for start, stop in zip(boundaries[:-1] + 1, boundaries[1:] + 1):
        if run.regime[start] == Regime.STICK:
            assert np.ptp(run.x_l[start:stop]) < 1e-12
    assert np.all(run.x_l_dot[stick] == 0.0)
    margin = FIGURE.mu_s * run.normal_force[stick] - np.abs(run.friction_force[stick])
    assert margin.min() > -1e-6


def test_slip_obeys_kinetic_friction_against_the_tip_velocity(forward_run: SimulationResult) -> None:
    run = forward_run
    slip = run.regime != Regime.STICK
    expected = -FIGURE.mu_k * run.regime[slip] * run.normal_force[slip]
    assert np.allclose(run.friction_force[slip], expected, rtol=1e-9, atol=1e-12)
    moving = slip & (np.abs(run.x_l_dot) > 1e-9)
    assert np.all(np.sign(run.x_l_dot[moving]) == run.regime[moving])


def test_geometry_and_dense_output_are_consistent(forward_run: SimulationResult) -> None:
    run = forward_run
    r = FIGURE.leg_length
    assert np.allclose(run.x, run.x_l + r * np.cos(run.theta), atol=1e-12)
    assert np.allclose(run.y, r * np.sin(run.theta), atol=1e-12)
    assert np.allclose(run.x_at(run.t[::50]), run.x[::50], atol=1e-12)


def test_tiny_drive_never_slips() -> None:
    run = simulate(FIGURE, Drive(1e-5, 10.0, sign=-1), 5.0)
    assert run.first_slip_time is None
    assert np.all(run.regime == Regime.STICK)
    assert np.all(run.x_l == 0.0)
    assert abs(run.mean_speed()) * 2.5 <= np.ptp(run.x)  # only the wobble, no net motion


def test_tiny_drive_of_the_robot_never_slips() -> None:
    run = simulate(ROBOT_60, Drive.from_hz(1e-12, 35e3), 2e-4)
    assert run.first_slip_time is None
    assert run.diagnostics.normal_force_min > 0.0


def test_experimental_drive_reports_the_papers_lift_and_negative_normal_force() -> None:
    run = simulate(ROBOT_60, Drive.from_hz(1e-8, 35.35e3), 2e-3)
    d = run.diagnostics
    assert 1e-7 < d.max_lift < 1e-5  # the paper's "max(y - R sin theta0) ~ 1e-6 m"
    assert d.normal_force_min < -1.0  # N < 0: the bilateral contact pulls the leg down
    assert 0.2 < d.negative_normal_fraction < 0.8
    assert 0.0 < run.mean_speed((1e-3, 2e-3)) <= speed_bound(ROBOT_60, run.drive.omega)


def test_slip_resonance_without_static_friction_breaks_the_model() -> None:
    """Fig. nostatic_res (b): mu_s = 0, mu_k = 0.11 at omega = 18 grows until the leg reaches vertical."""
    p = FIGURE.model_copy(update={"mu_s": 0.0, "mu_k": 0.11})
    with pytest.raises(AnalysisError, match="left \\(0, 90\\) deg"):
        simulate(p, Drive(0.0075, 18.0, sign=-1), 20.0)


def test_slip_between_the_equilibria_stays_bounded() -> None:
    """Fig. nostatic_res (a): mu_k = 0.14 keeps y between the slip equilibria and the response bounded."""
    p = FIGURE.model_copy(update={"mu_s": 0.0, "mu_k": 0.14})
    run = simulate(p, Drive(0.0075, 18.0, sign=-1), 20.0)
    assert np.ptp(run.theta) < 0.2


def test_tolerances_converge() -> None:
    from labrig.analysis.model.reference import ReferenceIntegrator

    drive = Drive(0.01, 30.0, sign=-1)
    tight = ReferenceIntegrator(FIGURE, drive, 10.0, rtol=1e-12).run().mean_speed()
    loose = ReferenceIntegrator(FIGURE, drive, 10.0, rtol=1e-9).run().mean_speed()
    assert loose == pytest.approx(tight, rel=1e-5)


def test_abs_normal_mode_runs_and_changes_the_answer() -> None:
    drive = Drive.from_hz(1e-8, 35e3)
    signed = simulate(ROBOT_60, drive, 5e-4)
    absolute = simulate(ROBOT_60, drive, 5e-4, normal="abs")
    assert absolute.normal == "abs"
    assert absolute.mean_speed() != pytest.approx(signed.mean_speed(), rel=0.1)
    slip = absolute.regime != Regime.STICK
    expected = -ROBOT_60.mu_k * absolute.regime[slip] * np.abs(absolute.normal_force[slip])
    # atol: at a sign change of N the sample straddles N = 0 (|N| ~ 1e-11 N against forces ~1 N)
    assert np.allclose(absolute.friction_force[slip], expected, rtol=1e-9, atol=1e-9)


def test_user_mistakes_raise_analysis_errors(forward_run: SimulationResult) -> None:
    with pytest.raises(AnalysisError, match="normal-force mode"):
        simulate(FIGURE, Drive(0.01, 30.0), 1.0, normal="bogus")
    with pytest.raises(AnalysisError, match="duration"):
        simulate(FIGURE, Drive(0.01, 30.0), 0.0)
    with pytest.raises(AnalysisError, match="window"):
        forward_run.mean_speed((5.0, 50.0))


def test_drive_definition() -> None:
    drive = Drive(0.01, 30.0, sign=-1, phase=0.5)
    t = np.array([0.0, 0.1])
    assert np.allclose(drive.eta(t), -0.01 * np.cos(30 * t + 0.5))
    assert np.allclose(drive.eta_ddot(t), 0.01 * 900 * np.cos(30 * t + 0.5))
    assert Drive.from_hz(1e-8, 1e3).omega == pytest.approx(2 * math.pi * 1e3)
    with pytest.raises(ValueError):
        Drive(0.01, 30.0, sign=2)
