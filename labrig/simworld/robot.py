"""The simulated robot: how fast it walks at a drive, from labrig.analysis.model plus a configurable reality gap."""

from __future__ import annotations

import hashlib
from functools import lru_cache

import numpy as np

from labrig.analysis.model import RobotParams, sweep_details
from labrig.bench_file import SimConfig


class SimRobot:
    """A robot whose true speed is the model's, with its own kappa, a frequency map, gains and scatter.

    The model's speed is the fast engine's with the grazing check on (`sweep_details(check_grazing=True)`).

    `robot` names the profile, so that a bench's per-robot gap (`[sim.robots.<name>]`) applies.

    The scatter is drawn per (visit, frequency) from a seeded generator: the n-th time the robot is driven
    at a frequency it has the n-th draw, so repeats differ and a rerun of the same plan sees the same robot.
    """

    def __init__(self, params: RobotParams, amplitude_per_volt: float, gap: SimConfig, robot: str = "") -> None:
        gap = gap.for_robot(robot)
        self.nominal = params
        update = {"kappa": params.kappa * gap.kappa_factor, "mu_k": params.mu_k * gap.mu_k_factor}
        if gap.damping is not None:
            update["damping"] = gap.damping
        self.true_params = RobotParams.model_validate({**params.model_dump(), **update})
        self.amplitude_per_volt = amplitude_per_volt
        self.gap = gap
        self._model_speed = lru_cache(maxsize=4096)(self._model_speed_uncached)

    def _model_speed_uncached(self, freq_hz: float, pzt_volts: float) -> float:
        shifted = max(self.gap.model_frequency(freq_hz), 1.0)
        # the grazing check (a rerun at twice the resolution, whose value is kept) costs ~3x a few ms per new drive
        # and keeps the sim robot's speed off the rounding-dependent values of grazing frequencies
        speed_m_s = float(sweep_details(self.true_params, np.array([shifted]), self.amplitude_per_volt * pzt_volts,
                                        check_grazing=True).speed[0])
        gain = self.gap.speed_gain * (self.gap.backward_gain if speed_m_s < 0 else 1.0)
        return speed_m_s * 1e3 * gain

    def mean_speed_mm_s(self, freq_hz: float, pzt_volts: float) -> float:
        """Speed averaged over repeats at this drive (no scatter)."""
        if pzt_volts <= 0:
            return 0.0
        return self._model_speed(round(freq_hz, 3), round(pzt_volts, 3))

    def speed_mm_s(self, freq_hz: float, pzt_volts: float, visit: int) -> float:
        """The speed on the `visit`-th drive at this frequency: the mean plus that visit's scatter."""
        mean = self.mean_speed_mm_s(freq_hz, pzt_volts)
        if mean == 0.0:
            return 0.0
        rng = np.random.default_rng(_seed(self.gap.seed, visit, freq_hz))
        rel, absolute = rng.standard_normal(2)
        return mean * (1 + self.gap.scatter_rel * rel) + self.gap.scatter_abs_mm_s * absolute


def _seed(seed: int, visit: int, freq_hz: float) -> int:
    digest = hashlib.sha256(f"{seed}:{visit}:{freq_hz:.3f}".encode()).digest()
    return int.from_bytes(digest[:8], "little")
