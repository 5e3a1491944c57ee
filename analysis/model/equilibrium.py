"""Static equilibria of the leg: under gravity alone (stick) and with kinetic friction in either slip direction."""

from __future__ import annotations

import math

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.params import RobotParams


def equilibrium_deflection(p: RobotParams, friction_sign: float = 0.0) -> float:
    """Delta = theta - theta0 solving Delta + (m g R / kappa)(cos theta + friction_sign mu_k sin theta) = 0.

    Solved for the small deflection itself, so stiff legs (Delta ~ 1e-7 rad) keep full relative precision.
    """
    load = p.mass * p.g * p.leg_length / p.kappa
    mu = friction_sign * p.mu_k

    def residual(delta: float) -> float:
        theta = p.theta0 + delta
        return delta + load * (math.cos(theta) + mu * math.sin(theta))

    lowest = 1e-12 - p.theta0
    if residual(lowest) >= 0.0:
        raise AnalysisError(
            "the leg collapses under gravity (no equilibrium angle above 0) — use a stiffer kappa or a lighter mass"
        )
    delta = 0.0
    for _ in range(50):
        theta = p.theta0 + delta
        slope = 1.0 + load * (mu * math.cos(theta) - math.sin(theta))
        if slope <= 0.0:
            break
        step = residual(delta) / slope
        delta -= step
        if abs(step) <= 1e-17 + 1e-15 * abs(delta):
            return delta
    from scipy.optimize import brentq  # rare fallback (Newton failed); scipy is slow to import

    return brentq(residual, lowest, 0.0, xtol=1e-300, rtol=4 * 2.3e-16, maxiter=500)


def theta_bar(p: RobotParams) -> float:
    """Static equilibrium angle: m g R cos(theta) + kappa (theta - theta0) = 0 (eq. inf_fric_theta_bar)."""
    return p.theta0 + equilibrium_deflection(p, 0.0)


def theta_bar_slip(p: RobotParams, direction: int) -> float:
    """Slip equilibrium angle for tip moving forward (+1, eq. delta_p) or backward (-1, eq. delta_n)."""
    return p.theta0 + equilibrium_deflection(p, float(direction))
