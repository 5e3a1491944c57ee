"""What a simulation returns: sampled time series, switching events, diagnostics and exact mean speeds."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.regimes import Regime

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class SwitchEvent:
    """One change of regime at time `t`."""

    t: float
    before: Regime
    after: Regime


@dataclass(frozen=True)
class Diagnostics:
    """How physical the run stayed: N_min (N), max(y - R sin theta0) (m), fraction of time with N < 0."""

    normal_force_min: float
    max_lift: float
    negative_normal_fraction: float


@dataclass(frozen=True)
class SimulationResult:
    """Time series of one run (SI units) with exact body/tip positions available through `x_at`/`tip_x_at`.

    Samples include every switching time; `regime` holds Regime values (0 stick, +1/-1 tip forward/backward)
    and `normal_force`/`friction_force` the ground's force on the leg in N.
    """

    params: RobotParams
    drive: Drive
    normal: str
    duration: float
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    x_l: np.ndarray
    x_dot: np.ndarray
    y_dot: np.ndarray
    theta_dot: np.ndarray
    x_l_dot: np.ndarray
    regime: np.ndarray
    normal_force: np.ndarray
    friction_force: np.ndarray
    events: tuple[SwitchEvent, ...]
    diagnostics: Diagnostics
    _body_x: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    _tip_x: Callable[[np.ndarray], np.ndarray] = field(repr=False)

    @property
    def first_slip_time(self) -> float | None:
        """Time the tip first leaves stick (0.0 when it slips at once); None when it never slips."""
        if self.regime.size and self.regime[0] != Regime.STICK:
            return 0.0
        for event in self.events:
            if event.after != Regime.STICK:
                return event.t
        return None

    def x_at(self, t: float | np.ndarray) -> np.ndarray:
        """Body (joint) x at any time in [0, duration], from the integrator's dense output."""
        return self._body_x(np.atleast_1d(np.asarray(t, dtype=float)))

    def tip_x_at(self, t: float | np.ndarray) -> np.ndarray:
        """Leg-tip x at any time in [0, duration]."""
        return self._tip_x(np.atleast_1d(np.asarray(t, dtype=float)))

    def _window(self, window: tuple[float, float] | None) -> tuple[float, float]:
        t0, t1 = (self.duration / 2, self.duration) if window is None else window
        if not 0.0 <= t0 < t1 <= self.duration * (1 + 1e-12):
            raise AnalysisError(
                f"speed window ({t0:g}, {t1:g}) s is not inside the run of {self.duration:g} s"
                " — give (t0, t1) with 0 <= t0 < t1 <= duration"
            )
        return t0, min(t1, self.duration)

    def mean_speed(self, window: tuple[float, float] | None = None) -> float:
        """Mean body speed (m/s) over `window=(t0, t1)`; default the second half of the run (the paper's measure)."""
        t0, t1 = self._window(window)
        x0, x1 = self.x_at(np.array([t0, t1]))
        return float((x1 - x0) / (t1 - t0))

    def to_frame(self) -> pd.DataFrame:
        """The time series as a table with unit-carrying column names."""
        import pandas as pd
        return pd.DataFrame({
            "t_s": self.t, "x_m": self.x, "y_m": self.y, "theta_rad": self.theta, "x_l_m": self.x_l,
            "x_dot_m_s": self.x_dot, "y_dot_m_s": self.y_dot, "theta_dot_rad_s": self.theta_dot,
            "x_l_dot_m_s": self.x_l_dot, "regime": self.regime, "normal_force_n": self.normal_force,
            "friction_force_n": self.friction_force,
        })

    def tip_mean_speed(self, window: tuple[float, float] | None = None) -> float:
        """Mean leg-tip speed (m/s) over `window`; differs from the body speed by the leg's swing."""
        t0, t1 = self._window(window)
        x0, x1 = self.tip_x_at(np.array([t0, t1]))
        return float((x1 - x0) / (t1 - t0))
