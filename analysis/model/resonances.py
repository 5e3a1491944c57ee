"""Linear resonances of the stick and slip regimes: as the paper prints them, exactly linearised, and stiff-leg."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from labrig.analysis.model.equilibrium import theta_bar, theta_bar_slip
from labrig.analysis.model.params import RobotParams

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Resonances:
    """Equilibrium angles (rad) and angular resonance frequencies (rad/s); `f_*` properties give them in Hz."""

    theta_bar: float
    theta_bar_p: float
    theta_bar_n: float
    omega_theta: float
    omega_y: float
    omega_yp: float
    omega_yn: float
    omega_yp_exact: float
    omega_yn_exact: float
    omega_yp_approx: float
    omega_yn_approx: float

    @property
    def f_theta(self) -> float:
        return self.omega_theta / _TWO_PI

    @property
    def f_y(self) -> float:
        return self.omega_y / _TWO_PI

    @property
    def f_yp(self) -> float:
        return self.omega_yp / _TWO_PI

    @property
    def f_yn(self) -> float:
        return self.omega_yn / _TWO_PI

    @property
    def f_yp_exact(self) -> float:
        return self.omega_yp_exact / _TWO_PI

    @property
    def f_yn_exact(self) -> float:
        return self.omega_yn_exact / _TWO_PI

    @property
    def f_yp_approx(self) -> float:
        return self.omega_yp_approx / _TWO_PI

    @property
    def f_yn_approx(self) -> float:
        return self.omega_yn_approx / _TWO_PI

    def frequencies_hz(self) -> dict[str, float]:
        """Every resonance as a frequency in Hz, keyed `f_theta`, `f_y`, `f_yp`, ... ."""
        return {"f" + f.name[len("omega"):]: getattr(self, f.name) / _TWO_PI
                for f in fields(self) if f.name.startswith("omega")}

    def as_dict(self) -> dict[str, float]:
        """Angles, angular frequencies and frequencies in one flat mapping."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(self.frequencies_hz())
        return values


def _slip_omega_sq(p: RobotParams, theta: float, direction: int, printed: bool) -> float:
    """Slip resonance squared: eq. omega_y_plus/minus (printed) or the exact linearisation of eq. full_y_eom."""
    mu = direction * p.mu_k
    delta = theta - p.theta0
    tan = math.tan(theta)
    cos_sq = math.cos(theta) ** 2
    if printed:
        bracket = tan + delta * (tan * tan - math.sin(theta) / cos_sq - 1.0)
    else:
        bracket = tan - delta
    numerator = 1.0 + delta * tan + mu * bracket
    return p.kappa * numerator / (p.leg_length**2 * p.mass * cos_sq * (1.0 + mu * tan) ** 2)


def _sqrt(value: float) -> float:
    return math.sqrt(value) if value > 0.0 else math.nan


def resonances(p: RobotParams) -> Resonances:
    """Equilibria and resonances of `p` (eqs. omega_theta_2, omega_y_2, omega_y_plus/minus and approximations)."""
    tb = theta_bar(p)
    tp = theta_bar_slip(p, +1)
    tn = theta_bar_slip(p, -1)
    stiff = p.kappa / (p.mass * p.leg_length**2) * (1.0 + (tb - p.theta0) * math.tan(tb))
    omega_theta = _sqrt(stiff)
    omega_y = omega_theta / math.cos(tb)
    tan_bar = math.tan(tb)
    return Resonances(
        theta_bar=tb,
        theta_bar_p=tp,
        theta_bar_n=tn,
        omega_theta=omega_theta,
        omega_y=omega_y,
        omega_yp=_sqrt(_slip_omega_sq(p, tp, +1, printed=True)),
        omega_yn=_sqrt(_slip_omega_sq(p, tn, -1, printed=True)),
        omega_yp_exact=_sqrt(_slip_omega_sq(p, tp, +1, printed=False)),
        omega_yn_exact=_sqrt(_slip_omega_sq(p, tn, -1, printed=False)),
        omega_yp_approx=_sqrt(omega_y**2 / (1.0 + p.mu_k * tan_bar)),
        omega_yn_approx=_sqrt(omega_y**2 / (1.0 - p.mu_k * tan_bar)),
    )


def speed_bound(p: RobotParams, omega: float) -> float:
    """The paper's upper bound on the mean speed (eq. max_avg_speed): (omega / 2 pi) R (1 - cos theta0), in m/s."""
    return omega / _TWO_PI * p.leg_length * (1.0 - math.cos(p.theta0))
