"""Power amplifiers between the generator and the PZT: the gain arithmetic and the drive limits.

The interface exists so that an amplifier with a remote interface can be added later; the Krohn-Hite
7602M in the lab has none, so its gain and ratings come from the operator, not from the instrument.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

from labrig.drivers.errors import DriverError, LimitExceeded


class Amplifier(ABC):
    """A voltage amplifier: converts load-side peak volts to generator Vpp and checks a drive against its ratings."""

    #: True only for amplifiers whose settings can be read or set over a remote interface.
    has_remote_interface: bool = False

    @property
    @abstractmethod
    def gain_v_per_v(self) -> float:
        """Voltage gain from the generator to the load."""

    @property
    @abstractmethod
    def input_impedance_ohm(self) -> float:
        """Input resistance seen by the generator (math.inf for high-Z): the generator's OUTP:LOAD."""

    @abstractmethod
    def generator_vpp_for(self, peak_v_at_load: float) -> float:
        """Generator amplitude (Vpp at the amplifier input) that gives `peak_v_at_load` volts peak at the output."""

    @abstractmethod
    def output_peak_v_for(self, generator_vpp: float) -> float:
        """Peak volts at the output for a generator amplitude of `generator_vpp` at the amplifier input."""

    @abstractmethod
    def check_drive(self, freq_hz: float, peak_v: float, load_capacitance_f: float) -> None:
        """Raise LimitExceeded if a sine of `peak_v` at `freq_hz` into a capacitive load exceeds a rating."""

    @abstractmethod
    def describe(self) -> str:
        """One line for logs and manifests: model, gain and ratings."""


class KrohnHite7602M(Amplifier):
    """Krohn-Hite 7602M wideband power amplifier, a manually set gain stage with no remote interface.

    No public manual or datasheet was found: gain, output voltage and current ratings, input impedance and
    slew rate must be read off the unit (nameplate, manual, front-panel gain setting) and entered by the
    operator.  Nothing here can confirm the real gain; the bench should ask the operator to confirm it.
    """

    model = "Krohn-Hite 7602M"

    def __init__(
        self,
        gain_v_per_v: float,
        max_output_v_peak: float,
        max_current_a_peak: float,
        input_impedance_ohm: float,
        slew_v_per_us: float | None = None,
    ) -> None:
        _require_positive("gain_v_per_v", gain_v_per_v, "V/V")
        _require_positive("max_output_v_peak", max_output_v_peak, "V")
        _require_positive("max_current_a_peak", max_current_a_peak, "A")
        if not (input_impedance_ohm > 0):  # math.inf is allowed: a high-Z input
            raise DriverError(f"amplifier input_impedance_ohm must be > 0, got {input_impedance_ohm}",
                              "give the amplifier's input resistance in Ω, or inf for a high-Z input")
        if slew_v_per_us is not None:
            _require_positive("slew_v_per_us", slew_v_per_us, "V/µs")
        self._gain = float(gain_v_per_v)
        self.max_output_v_peak = float(max_output_v_peak)
        self.max_current_a_peak = float(max_current_a_peak)
        self._input_impedance = float(input_impedance_ohm)
        self.slew_v_per_us = None if slew_v_per_us is None else float(slew_v_per_us)

    @property
    def gain_v_per_v(self) -> float:
        """The gain the operator set on the front panel (V/V)."""
        return self._gain

    @property
    def input_impedance_ohm(self) -> float:
        """Input resistance in Ω (math.inf for high-Z); use it as the generator's OUTP:LOAD."""
        return self._input_impedance

    def generator_vpp_for(self, peak_v_at_load: float) -> float:
        """Vpp at the generator = 2 · Vpk / gain."""
        if not (math.isfinite(peak_v_at_load) and peak_v_at_load >= 0):
            raise LimitExceeded(f"drive voltage {peak_v_at_load} V peak is not a non-negative number",
                                "give the peak voltage at the PZT in volts")
        return 2.0 * peak_v_at_load / self._gain

    def output_peak_v_for(self, generator_vpp: float) -> float:
        """Vpk at the output = gain · Vpp / 2."""
        return self._gain * generator_vpp / 2.0

    def check_drive(self, freq_hz: float, peak_v: float, load_capacitance_f: float) -> None:
        """Check output voltage, current I = 2πfCV and (if rated) slew 2πfV against the ratings."""
        if not (math.isfinite(freq_hz) and freq_hz > 0):
            raise LimitExceeded(f"drive frequency {freq_hz} Hz is not a positive number", "give it in Hz")
        if not (math.isfinite(load_capacitance_f) and load_capacitance_f >= 0):
            raise LimitExceeded(f"load capacitance {load_capacitance_f} F is not a non-negative number",
                                "give the PZT's capacitance in farads in the robot profile")
        if not (math.isfinite(peak_v) and peak_v >= 0):
            raise LimitExceeded(f"drive voltage {peak_v} V peak is not a non-negative number",
                                "give the peak voltage at the PZT in volts")
        if peak_v > self.max_output_v_peak:
            raise LimitExceeded(
                f"{self.model} output {peak_v:g} V peak exceeds its {self.max_output_v_peak:g} V peak rating",
                "lower the drive voltage, or correct max_output_v_peak in the bench file",
            )
        current = 2 * math.pi * freq_hz * load_capacitance_f * peak_v
        if current > self.max_current_a_peak:
            raise LimitExceeded(
                f"{self.model} would have to source {current:.3g} A peak into {load_capacitance_f:.3g} F at "
                f"{freq_hz:g} Hz, {peak_v:g} V peak, above its {self.max_current_a_peak:g} A peak rating",
                "lower the voltage or the top frequency, or use an amplifier rated for more current",
            )
        if self.slew_v_per_us is not None:
            slew = 2 * math.pi * freq_hz * peak_v / 1e6
            if slew > self.slew_v_per_us:
                raise LimitExceeded(
                    f"{self.model} would need {slew:.3g} V/µs at {freq_hz:g} Hz, {peak_v:g} V peak, above its "
                    f"{self.slew_v_per_us:g} V/µs slew rate",
                    "lower the voltage or the top frequency, or correct slew_v_per_us in the bench file",
                )

    def describe(self) -> str:
        """E.g. `Krohn-Hite 7602M (manual gain, no remote interface): gain 20 V/V, ≤ 200 V peak, ...`."""
        impedance = "high-Z" if math.isinf(self._input_impedance) else f"{self._input_impedance:g} Ω"
        slew = "" if self.slew_v_per_us is None else f", slew ≤ {self.slew_v_per_us:g} V/µs"
        return (
            f"{self.model} (manual gain, no remote interface): gain {self._gain:g} V/V, "
            f"≤ {self.max_output_v_peak:g} V peak, ≤ {self.max_current_a_peak:g} A peak, input {impedance}{slew}"
        )


def _require_positive(name: str, value: float, unit: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise DriverError(f"amplifier {name} must be a positive number of {unit}, got {value!r}",
                          "correct it in the bench file")
