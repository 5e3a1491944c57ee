"""Linear analysis of the model: the paper's printed resonances, equilibria and the speed bound."""

from __future__ import annotations

import math

import pytest

from labrig.analysis.model import RobotParams, resonances, speed_bound
from labrig.analysis.model.equilibrium import equilibrium_deflection

EXAMPLE = dict(mass=1.0, leg_length=1.0, theta0=math.pi / 3, kappa=100.0, mu_s=0.0, g=9.8)


def _example(mu_k: float) -> RobotParams:
    return RobotParams(mu_k=mu_k, **EXAMPLE)


def test_perfect_slip_resonance_as_printed() -> None:
    assert round(resonances(_example(0.14)).omega_y, 2) == 17.56


@pytest.mark.parametrize(("mu_k", "omega_yp", "omega_yn"), [(0.14, 15.77, 20.17), (0.11, 16.11, 19.51)])
def test_slip_resonances_as_printed(mu_k: float, omega_yp: float, omega_yn: float) -> None:
    res = resonances(_example(mu_k))
    assert round(res.omega_yp, 2) == omega_yp
    assert round(res.omega_yn, 2) == omega_yn


def test_slip_resonance_is_perfect_slip_over_cos() -> None:
    res = resonances(_example(0.14))
    assert res.omega_y == pytest.approx(res.omega_theta / math.cos(res.theta_bar), rel=1e-14)


def test_equilibria_solve_their_equations_and_are_ordered() -> None:
    p = _example(0.14)
    res = resonances(p)
    load = p.mass * p.g * p.leg_length / p.kappa
    assert res.theta_bar - p.theta0 + load * math.cos(res.theta_bar) == pytest.approx(0.0, abs=1e-14)
    for theta, sign in ((res.theta_bar_p, 1), (res.theta_bar_n, -1)):
        residual = theta - p.theta0 + load * (math.cos(theta) + sign * p.mu_k * math.sin(theta))
        assert residual == pytest.approx(0.0, abs=1e-14)
    # eqs. delta_p/delta_n put the forward-slip equilibrium lowest; the paper's eq. theta_p_gt_theta_n
    # states the reverse order, which contradicts them (see docs/model.md).
    assert res.theta_bar_p < res.theta_bar < res.theta_bar_n


@pytest.mark.parametrize("direction", [1, -1])
def test_exact_variant_linearises_the_nonlinear_slip_equation(direction: int) -> None:
    """omega^2 = -d(yddot)/dy at the slip equilibrium, by finite differences of eq. full_y_eom."""
    p = _example(0.14)
    res = resonances(p)
    theta_eq = res.theta_bar_p if direction == 1 else res.theta_bar_n

    def yddot(y: float) -> float:
        theta = math.asin(y / p.leg_length)
        torque = p.kappa * (theta - p.theta0)
        return -p.g - torque / (p.mass * p.leg_length * math.cos(theta)) / (
            1 + p.mu_k * direction * math.tan(theta))

    y0 = p.leg_length * math.sin(theta_eq)
    h = 1e-6
    omega_sq = -(yddot(y0 + h) - yddot(y0 - h)) / (2 * h)
    exact = res.omega_yp_exact if direction == 1 else res.omega_yn_exact
    printed = res.omega_yp if direction == 1 else res.omega_yn
    assert exact == pytest.approx(math.sqrt(omega_sq), rel=1e-7)
    assert abs(printed / exact - 1) > 1e-3  # the printed formula differs (by ~0.2 % here)


def test_stiff_legs_make_all_variants_agree() -> None:
    p = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
    res = resonances(p)
    assert res.omega_yp == pytest.approx(res.omega_yp_exact, rel=1e-6)
    assert res.omega_yp_approx == pytest.approx(res.omega_yp_exact, rel=1e-5)
    assert res.omega_yn_approx == pytest.approx(res.omega_yn_exact, rel=1e-5)
    # The research notes' values for the 60deg profile (kHz).
    assert res.f_theta / 1e3 == pytest.approx(18.14, abs=0.01)
    assert res.f_y / 1e3 == pytest.approx(36.29, abs=0.01)
    assert res.f_yp / 1e3 == pytest.approx(29.11, abs=0.01)
    assert res.f_yn / 1e3 == pytest.approx(54.35, abs=0.01)


def test_frequencies_are_angular_frequencies_over_two_pi() -> None:
    res = resonances(_example(0.11))
    hz = res.frequencies_hz()
    assert set(hz) == {"f_theta", "f_y", "f_yp", "f_yn", "f_yp_exact", "f_yn_exact", "f_yp_approx", "f_yn_approx"}
    assert hz["f_yn_exact"] == pytest.approx(res.omega_yn_exact / (2 * math.pi))
    assert res.f_theta == pytest.approx(res.omega_theta / (2 * math.pi))


def test_small_deflection_keeps_relative_precision() -> None:
    p = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
    delta = equilibrium_deflection(p)
    load = p.mass * p.g * p.leg_length / p.kappa
    assert delta + load * math.cos(p.theta0 + delta) == pytest.approx(0.0, abs=1e-22)


def test_speed_bound_formula() -> None:
    p = _example(0.14)
    assert speed_bound(p, 30.0) == pytest.approx(30.0 / (2 * math.pi) * 1.0 * 0.5)


def test_params_reject_undefined_backward_slip() -> None:
    with pytest.raises(ValueError, match="tan"):
        RobotParams(mass=1, leg_length=1, theta0=1.4, kappa=100, mu_s=0.3, mu_k=0.3)
