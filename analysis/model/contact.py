"""Contact forces and switching tests of the dry-friction model: the reference integrator's own formulation.

Moment balance on the massless leg ties the ground force (f, N) to the joint torque tau:
R sin(theta) f - R cos(theta) N = tau. Stick adds "tip acceleration = 0"; slip in direction s adds
f = -mu_k s N (or -mu_k s |N| with normal="abs"). The law's structure (events, transitions) is `laws.LAWS`;
`ContactModel` implements its forces (`laws.ContactForces`).
"""

from __future__ import annotations

import math

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.laws import LAWS, unknown_law
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.regimes import Regime


class ContactModel:
    """Forces and switching tests for one robot, drive and contact law (`spec`, from `laws.LAWS`)."""

    def __init__(self, p: RobotParams, drive: Drive, normal: str) -> None:
        if normal not in LAWS:
            raise AnalysisError(unknown_law(normal))
        self.p = p
        self.drive = drive
        self.normal = normal
        self.spec = LAWS[normal]
        self.use_abs = self.spec.abs_friction
        self.drive_accel = -drive.sign * drive.amplitude * drive.omega**2
        #: Force margin guarding stick -> slip against grazing (1e-9 of the largest normal load).
        self.tol_force = 1e-9 * p.mass * (p.g + drive.amplitude * drive.omega**2)

    def gravity(self, t: float) -> float:
        """G(t) = g + eta''(t)."""
        return self.p.g + self.drive_accel * math.cos(self.drive.omega * t + self.drive.phase)

    def torque(self, delta: float, theta_dot: float) -> float:
        """Joint torque kappa (theta - theta0) + zeta theta'."""
        return self.p.kappa * delta + self.p.damping * theta_dot

    def stick_forces(self, t: float, delta: float, theta_dot: float) -> tuple[float, float]:
        """(f, N) the ground must supply to keep the tip fixed."""
        p = self.p
        theta = p.theta0 + delta
        c, s = math.cos(theta), math.sin(theta)
        tau_r = self.torque(delta, theta_dot) / p.leg_length
        load = p.mass * (self.gravity(t) * s - p.leg_length * theta_dot * theta_dot)
        return c * load + s * tau_r, s * load - c * tau_r

    def slip_sigma(self, delta: float, theta_dot: float) -> float:
        """sigma of a slip starting here: the sign of N (that of -tau) under an |N| law, else 1."""
        if not self.use_abs:
            return 1.0
        return -1.0 if self.torque(delta, theta_dot) > 0.0 else 1.0

    def slip_forces(self, delta: float, theta_dot: float, direction: int, sigma: float) -> tuple[float, float]:
        """(f, N) while the tip slides in `direction`; `sigma` is the sign used for |N| (1 when signed)."""
        p = self.p
        theta = p.theta0 + delta
        mu = p.mu_k * direction * sigma
        denominator = math.cos(theta) + mu * math.sin(theta)
        if denominator <= 0.0:
            raise AnalysisError(
                f"backward slip is undefined at theta = {math.degrees(theta):.2f} deg (cos theta <= mu_k sin theta)"
                " — the model breaks down; lower the drive amplitude or add damping"
            )
        normal = -self.torque(delta, theta_dot) / (p.leg_length * denominator)
        return -mu * normal, normal

    def switch_margins(self, t: float, delta: float, theta_dot: float) -> tuple[float, float]:
        """Event functions (backward, forward) of stick: slip in that direction starts when one crosses zero."""
        p = self.p
        f, normal = self.stick_forces(t, delta, theta_dot)
        bearing = abs(normal) if self.use_abs else normal
        sigma = self.slip_sigma(delta, theta_dot)
        f_back, _ = self.slip_forces(delta, theta_dot, -1, sigma)
        f_fwd, _ = self.slip_forces(delta, theta_dot, +1, sigma)
        # Tip acceleration the slip equations would give, in force units; its sign must match the slip.
        accel_back = f_back - f
        accel_fwd = f_fwd - f
        backward = max(p.mu_s * bearing - f, accel_back) + self.tol_force
        forward = max(p.mu_s * bearing + f, -accel_fwd) + self.tol_force
        return backward, forward

    def decide(self, t: float, delta: float, theta_dot: float, ended: Regime | None = None) -> Regime:
        """Regime the tip takes from rest at this state; `ended` is the slip that just stopped (not restarted)."""
        backward, forward = self.switch_margins(t, delta, theta_dot)
        if backward > 0.0 and forward > 0.0:
            return Regime.STICK
        choice = Regime.BACKWARD if backward <= forward else Regime.FORWARD
        return Regime.STICK if choice == ended else choice
