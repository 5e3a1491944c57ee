"""The sim bench's paper-calibrated robots: the reality gap that makes a sim sweep show the paper's findings.

The gap is phenomenological, stated as such: kappa is the effective kappa whose 2-ms forward peak sits at the
measured frequency; above the zero-speed gap a linear frequency map moves the model's backward peak to the
measured one; a backward gain sets the forward/backward ratio to the measured ~5x. Nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass

from labrig.paper.findings import Findings
from labrig.paper.theory import SweepFeatures, effective_kappa, model_features
from labrig.robot import load_robot


@dataclass(frozen=True)
class RobotCalibration:
    """What `[sim.robots.<name>]` in the sim bench file must hold, and the model features it was derived from."""

    name: str
    kappa: float
    kappa_factor: float
    freq_map_hz: list[tuple[float, float]]
    backward_gain: float
    model: SweepFeatures  # at the effective kappa, on the bench's frequency axis before the map

    def as_toml(self) -> str:
        knots = ", ".join(f"[{a:.1f}, {b:.1f}]" for a, b in self.freq_map_hz)
        return (f"[sim.robots.{self.name}]\nkappa_factor = {self.kappa_factor:.4f}\nfreq_shift_hz = 0.0\n"
                f"backward_gain = {self.backward_gain:.3f}\nfreq_map_hz = [{knots}]\n")


def calibrate(f: Findings, name: str) -> RobotCalibration:
    """Derive the calibrated gap of one robot from the paper's measured findings."""
    prof = load_robot(name)
    measured = f.experiment.robots[name]
    amplitude = prof.amplitude_for(f.experiment.volts)
    kappa = effective_kappa(prof, measured.forward_peak_hz, amplitude)
    model = model_features(prof.params.model_copy(update={"kappa": kappa}), amplitude)
    knee = 0.5 * (model.forward_peak_hz + model.backward_peak_hz)  # inside the zero-speed gap
    knots = [(1e3, 1e3), (knee, knee), (measured.backward_hz, model.backward_peak_hz)]  # identity below the knee
    gain = model.ratio / f.experiment.forward_to_backward
    return RobotCalibration(name, kappa, kappa / prof.params.kappa, knots, gain, model)
