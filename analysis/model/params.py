"""Physical parameters of the one-leg dry-friction bristle-bot model (SI units throughout)."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator


class RobotParams(BaseModel):
    """Point mass on a massless rigid leg with a torsional spring at the joint, standing on a dry surface."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    mass: float = Field(gt=0, description="robot mass m in kg")
    leg_length: float = Field(gt=0, description="leg length R in m")
    theta0: float = Field(gt=0, lt=math.pi / 2, description="unloaded leg angle from the ground in rad")
    kappa: float = Field(gt=0, description="torsional spring constant in N·m/rad")
    mu_s: float = Field(ge=0, description="static friction coefficient")
    mu_k: float = Field(ge=0, description="kinetic friction coefficient")
    g: float = Field(default=9.8, gt=0, description="gravity in m/s²")
    damping: float = Field(default=0.0, ge=0,
                           description="torsional damping coefficient zeta of the leg joint in N·m·s/rad")

    def doubts(self) -> list[str]:
        """Parameter choices the model computes but a researcher would want to hear about (one line each)."""
        found = []
        if self.mu_k > self.mu_s:
            found.append(f"mu_k {self.mu_k:g} is above mu_s {self.mu_s:g}: kinetic friction above static friction is "
                         "not the dry friction the paper models (a slip would need more force to go on than to "
                         "start); the model runs it, but check the values")
        return found

    @model_validator(mode="after")
    def _backward_slip_is_defined(self) -> RobotParams:
        # Backward slip divides by cos(theta) - mu_k sin(theta); it must stay positive at theta0.
        if self.mu_k * math.tan(self.theta0) >= 1.0:
            raise ValueError("mu_k * tan(theta0) must be below 1 for backward slip to be defined")
        return self
