"""The unilateral law's flight phase for the reference integrator, in closed form (see docs/model.md).

In flight the joint torque is zero (massless leg, no ground force): theta - theta0 relaxes as
delta_l exp(-kappa t / zeta), or stays at its lift-off value (zeta = 0, where lift-off has tau = 0); the mass
flies freely in the surface frame, x'' = 0, y'' = -G(t). Touchdown is the first root of the tip height.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from labrig.analysis.model.params import RobotParams


class Flight:
    """One flight from lift-off at t0 with body deviations u0 = (dx, dy, x', y') and leg deflection delta0."""

    def __init__(self, p: RobotParams, accel: float, omega: float, phase: float, t0: float, u0: np.ndarray,
                 delta0: float) -> None:
        self.p, self.accel, self.omega, self.phase = p, accel, omega, phase
        self.t0, self.u0, self.delta0 = t0, np.asarray(u0, dtype=float), delta0
        self.rate = p.kappa / p.damping if p.damping > 0 else 0.0

    def delta(self, t: np.ndarray | float) -> np.ndarray:
        """theta - theta0 of the unloaded leg."""
        tau = np.asarray(t, dtype=float) - self.t0
        return self.delta0 * np.exp(-self.rate * tau) if self.rate > 0 else np.full(np.shape(tau), self.delta0)

    def delta_dot(self, t: np.ndarray | float) -> np.ndarray:
        return -self.rate * self.delta(t)

    def body(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(dx, dy, x', y') at t: free flight under G(t) = g + accel cos(omega t + phase)."""
        tau = np.asarray(t, dtype=float) - self.t0
        a = self.omega * self.t0 + self.phase
        u = self.omega * tau
        half = np.sin(0.5 * u)
        sin_minus = np.where(np.abs(u) < 0.1, -u**3 / 6 * (1 - u**2 / 20 * (1 - u**2 / 42 * (1 - u**2 / 72))),
                             np.sin(u) - u)
        bracket = -2.0 * math.cos(a) * half * half - math.sin(a) * sin_minus
        dx0, dy0, xd, yd = self.u0
        dy = dy0 + yd * tau - 0.5 * self.p.g * tau**2 + self.accel / self.omega**2 * bracket
        vy = yd - self.p.g * tau - self.accel / self.omega * 2.0 * np.cos(a + 0.5 * u) * half
        return dx0 + xd * tau, dy, np.full(np.shape(tau), xd), vy

    def height(self, t: float) -> float:
        """Tip height above the ground (m)."""
        _dx, dy, _xd, _vy = self.body(t)
        s0 = math.sin(self.p.theta0)
        theta = self.p.theta0 + float(self.delta(t))
        return float(self.p.leg_length * s0 + dy - self.p.leg_length * math.sin(theta))

    def touchdown(self, step: float, t_stop: float) -> float:
        """Time of touchdown (or t_stop if the tip is still up then); bracketed on a scan, then brentq."""
        def per_tau(t: float) -> float:
            return self.height(t) / (t - self.t0)

        lo = self.t0
        hi = self.t0 + step
        while True:
            hi = min(hi, t_stop)
            if per_tau(hi) <= 0.0:
                break
            if hi >= t_stop:
                return t_stop
            lo, hi = hi, hi + step
        if lo == self.t0:
            lo = self.t0 + 1e-9 * step
            if per_tau(lo) <= 0.0:
                return self.t0  # the tip cannot leave
        return brentq(per_tau, lo, hi, xtol=1e-15 * step, rtol=1e-15, maxiter=200)
