"""Three cases where the emulator used to differ from the 33220A User's Guide (issue 31), and the colon form
`FUNC:SIN` that the Guide's SCPI syntax rules make an undefined header.

Each docstring quotes what the Guide says (paraphrased from the User's Guide's command reference; the exact
page text was not in the search corpus, so the words are the Guide's rule as the issue and
../shared/research/instruments.md record it, not a verbatim quotation)."""

from __future__ import annotations

import pytest

from labrig.drivers.sim.e33220a import Emulator33220A


@pytest.fixture
def emu() -> Emulator33220A:
    return Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)


def test_the_pulse_width_survives_a_square_wave_at_15_mhz(emu):
    """Guide, FUNCtion:PULSe:WIDTh and PULSe:PERiod: the width is adjusted "to accommodate the specified
    period" of the *pulse* waveform, and a function's settings are kept when another function is selected,
    so a 15 MHz square wave must not clip the 100 µs pulse width stored for later."""
    assert emu.handle("FUNC:PULS:WIDT?") == "+1.000000000000000E-04"
    emu.handle("FUNC SQU;:FREQ 15e6;:FREQ 1e3;:FUNC PULS")
    assert float(emu.handle("FUNC:PULS:WIDT?")) == pytest.approx(100e-6)
    assert emu.error_queue() == []


def test_selecting_pulses_at_a_short_period_still_fits_the_width(emu):
    """Guide: "the function generator will adjust the pulse width ... to accommodate the specified period"
    (with a Settings conflict): the check runs when pulses are selected at a period the width cannot fit."""
    emu.handle("FUNC SQU;:FREQ 1e6;:FUNC PULS")  # 1 µs period, 100 µs stored width
    width = float(emu.handle("FUNC:PULS:WIDT?"))
    assert width == pytest.approx(1e-6 - 1.6 * 5e-9)
    assert [code for code, _ in emu.error_queue()] == [-221]


def test_autorange_once_leaves_autoranging_off(emu):
    """Guide, VOLTage:RANGe:AUTO {OFF|ON|ONCE}: "ONCE" performs an immediate autorange and then turns
    autoranging off, so the query then returns "0"."""
    assert emu.handle("VOLT:RANG:AUTO?") == "1"
    emu.handle("VOLT:RANG:AUTO ONCE")
    assert emu.handle("VOLT:RANG:AUTO?") == "0"
    emu.handle("VOLT:RANG:AUTO ON")
    assert emu.handle("VOLT:RANG:AUTO?") == "1"
    assert emu.error_queue() == []


def test_peak_to_peak_attribute_is_on_the_zero_to_one_scale(emu):
    """Guide, DATA:ATTRibute:PTPeak?: returns a value from "0" to "+1.0"; "+1.0" means the waveform uses
    the full amplitude (its points span the whole -1 to +1 range)."""
    emu.handle("DATA VOLATILE, -1, 0, 1, 0")
    assert float(emu.handle("DATA:ATTR:PTP? VOLATILE")) == pytest.approx(1.0)
    emu.handle("DATA VOLATILE, 0, 0.25, 0.5, 0.25")
    assert float(emu.handle("DATA:ATTR:PTP? VOLATILE")) == pytest.approx(0.25)
    emu.handle("DATA VOLATILE, 0.3, 0.3, 0.3, 0.3")
    assert float(emu.handle("DATA:ATTR:PTP? VOLATILE")) == 0.0
    assert emu.error_queue() == []


@pytest.mark.parametrize("header", ["FUNC:SIN", "FUNCtion:SINusoid", "FUNC:NOIS"])
def test_a_function_name_written_as_a_subnode_is_an_undefined_header(emu, header):
    """Guide, SCPI syntax: a colon separates a keyword from a *lower-level keyword*, and a parameter is
    separated from its command by a space (`FUNCtion {SINusoid|SQUare|...}`). SIN is a parameter of FUNCtion,
    not a node under it (only SQUare, RAMP, PULSe and USER have sub-commands), so `FUNC:SIN` is -113."""
    emu.handle("FUNC SQU")
    assert emu.handle(header) is None
    assert emu.handle("FUNC?") == "SQU"  # unchanged
    assert emu.error_queue() == [(-113, "Undefined header")]
