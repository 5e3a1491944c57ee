"""The PZT voltages a bench can drive, stated in PZT volts: the one check `run-sweep` and `bench check` share."""

from __future__ import annotations

from labrig.bench_file import BenchConfig
from labrig.drivers.agilent33220a import amplitude_range_vpp
from labrig.errors import ConfigError


def check_pzt_volts(config: BenchConfig, volts: float, option: str = "--volts") -> None:
    """Raise `ConfigError` (in PZT terms, naming the limit) unless `volts` peak at the PZT is within the bench's
    safety limit, the amplifier's rating and what the generator can give through the amplifier's gain."""
    amp = config.amplifier
    if volts > config.safety.max_pzt_volts:
        raise ConfigError(f"{option} {volts:g} V exceeds safety.max_pzt_volts = {config.safety.max_pzt_volts:g} V "
                          f"of bench {config.name}",
                          "lower --volts, or raise the limit in the bench file if the PZT and amplifier allow it")
    if volts > amp.max_output_v_peak:
        raise ConfigError(f"{option} {volts:g} V exceeds the amplifier's rating of {amp.max_output_v_peak:g} V peak",
                          "lower --volts")
    low_vpp, high_vpp = amplitude_range_vpp(amp.generator_load_ohm)
    vpp = 2.0 * volts / amp.gain_v_per_v
    if vpp < low_vpp:
        raise ConfigError(f"{option} {volts:g} V at the PZT is below what the bench can drive: it needs "
                          f"{vpp:.3g} Vpp from the generator, whose minimum is {low_vpp:g} Vpp "
                          f"(gain {amp.gain_v_per_v:g} V/V)",
                          f"give at least {low_vpp * amp.gain_v_per_v / 2:.3g} V, or lower the amplifier's gain")
    if vpp > high_vpp:
        raise ConfigError(f"{option} {volts:g} V at the PZT needs {vpp:.3g} Vpp from the generator, above its "
                          f"maximum of {high_vpp:g} Vpp (gain {amp.gain_v_per_v:g} V/V)",
                          f"give at most {high_vpp * amp.gain_v_per_v / 2:.3g} V, or raise the amplifier's gain")
