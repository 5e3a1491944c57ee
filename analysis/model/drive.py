"""The vertical drive eta(t) = sign * A cos(omega t + phase) and the modulated gravity G(t) = g + eta''(t)."""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

#: A duration within this fraction of a period of a whole number of periods counts as that whole number.
WHOLE_PERIOD_TOL = 1e-6


class Drive(BaseModel):
    """Sinusoidal surface (or on-board actuator) displacement; the paper's sweep uses sign=+1, its figures -1."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    amplitude: float = Field(ge=0, description="displacement amplitude A in m")
    omega: float = Field(gt=0, description="angular frequency in rad/s")
    sign: int = Field(default=1, description="+1 for +A cos(omega t), -1 for -A cos(omega t)")
    phase: float = Field(default=0.0, description="phase in rad")

    def __init__(self, amplitude: float, omega: float, sign: int = 1, phase: float = 0.0) -> None:
        super().__init__(amplitude=amplitude, omega=omega, sign=sign, phase=phase)

    @field_validator("sign")
    @classmethod
    def _unit_sign(cls, value: int) -> int:
        if value not in (1, -1):
            raise ValueError("sign must be +1 or -1")
        return value

    @classmethod
    def from_hz(cls, amplitude: float, freq_hz: float, sign: int = 1, phase: float = 0.0) -> Drive:
        """Drive at `freq_hz` (Hz) instead of an angular frequency."""
        return cls(amplitude, 2.0 * math.pi * freq_hz, sign, phase)

    @property
    def period(self) -> float:
        return 2.0 * math.pi / self.omega

    def whole_periods(self, duration: float) -> int:
        """Whole drive periods in `duration` s, counted on the drive's own clock.

        A duration that is a whole number of periods up to WHOLE_PERIOD_TOL of a period (0.1 s at 31.37 kHz is
        3137.0000000000005 periods by float division) counts that number, not one fewer or one more.
        """
        periods = duration / self.period
        nearest = round(periods)
        return int(nearest) if abs(periods - nearest) <= WHOLE_PERIOD_TOL else int(math.floor(periods))

    def eta(self, t: float | np.ndarray) -> float | np.ndarray:
        """Displacement eta(t) in m."""
        return self.sign * self.amplitude * np.cos(self.omega * t + self.phase)

    def eta_ddot(self, t: float | np.ndarray) -> float | np.ndarray:
        """Acceleration eta''(t) in m/s²."""
        return -self.sign * self.amplitude * self.omega**2 * np.cos(self.omega * t + self.phase)

    def gravity(self, g: float, t: float | np.ndarray) -> float | np.ndarray:
        """G(t) = g + eta''(t), the gravity felt in the surface frame."""
        return g + self.eta_ddot(t)
