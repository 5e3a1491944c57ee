"""The paper's printed numbers and measured findings, shipped as `findings.toml` and read into pydantic models."""

from __future__ import annotations

import math
import tomllib
from functools import lru_cache
from importlib import resources

from pydantic import BaseModel, ConfigDict

from labrig.analysis.model import RobotParams


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Example(_Strict):
    kappa: float
    mass: float
    leg_length: float
    g: float
    theta0_deg: float
    mu_s: float
    mu_k: float
    amplitude: float
    backward_omega: float
    forward_omega: float
    initial_stick_s: float

    def params(self, **overrides: float) -> RobotParams:
        """The example robot, with any field (e.g. mu_k) overridden."""
        values = dict(mass=self.mass, leg_length=self.leg_length, theta0=math.radians(self.theta0_deg),
                      kappa=self.kappa, mu_s=self.mu_s, mu_k=self.mu_k, g=self.g)
        return RobotParams(**{**values, **overrides})


class Sling(_Strict):
    mu_k: float
    forward_amplitude: float
    backward_amplitude: float


class ResonanceCase(_Strict):
    mu_k: float
    omega_yp: float
    omega_yn: float


class ResonancePair(_Strict):
    mu_s: float
    amplitude: float
    omega: float
    omega_y: float
    digits: int
    nonresonant: ResonanceCase
    resonant: ResonanceCase


class TheorySweep(_Strict):
    amplitude: float
    start_hz: float
    stop_hz: float
    stated_kappa: float
    max_lift_m: float


class MeasuredRobot(_Strict):
    forward_peak_hz: float
    backward_hz: float


class Experiment(_Strict):
    volts: float
    step_hz: float
    forward_to_backward: float
    robots: dict[str, MeasuredRobot]


class Findings(_Strict):
    """Everything `findings.toml` holds."""

    example: Example
    sling: Sling
    resonance: ResonancePair
    sweep: TheorySweep
    experiment: Experiment


@lru_cache(maxsize=1)
def load_findings() -> Findings:
    """The shipped table of the paper's numbers (read once)."""
    text = resources.files("labrig.paper").joinpath("findings.toml").read_text(encoding="utf-8")
    return Findings.model_validate(tomllib.loads(text))
