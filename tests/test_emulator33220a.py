"""The 33220A emulator: SCPI syntax, the error queue, clipping, OUTP:LOAD semantics, timing, robustness."""

from __future__ import annotations

import math
import time

import pytest
from emulator_helpers import SettableClock
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labrig.drivers.sim.emulator33220a import ERROR_QUEUE_DEPTH, Emulator33220A

ERR = "SYST:ERR?"
NO_ERROR = '+0,"No error"'


@pytest.fixture
def emu() -> Emulator33220A:
    return Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)


def errors(emu: Emulator33220A) -> list[str]:
    """Read the whole error queue through SCPI, as a client would."""
    read = []
    while (reply := emu.handle(ERR)) != NO_ERROR:
        read.append(reply)
    return read


# ----- syntax ------------------------------------------------------------------------------------

@pytest.mark.parametrize("command", [
    "FREQ 2000", "FREQuency 2000", "freq 2000", "fReQuEnCy 2000", "SOUR:FREQ 2000", "source:frequency 2000",
    ":FREQ 2000", ":SOURce:FREQ 2000", "FREQ 2 KHZ", "FREQ 2kHz", "FREQ 2e3", "FREQ +2.0E+03", "  FREQ 2000  ",
    "FREQ 2000\r",
])
def test_short_long_case_and_optional_source_forms(emu, command):
    assert emu.handle(command) is None
    assert emu.handle("FREQ?") == "+2.000000000000000E+03"
    assert errors(emu) == []


@pytest.mark.parametrize("bad", ["FREQU 2000", "FRE 2000", "FREQ1 2000", "SOURce:OUTP ON", "*FOO", "VOLT:OFFSET:X 1"])
def test_unknown_headers_queue_minus_113(emu, bad):
    emu.handle(bad)
    assert errors(emu) == ['-113,"Undefined header"']


def test_semicolons_join_commands_and_queries(emu):
    assert emu.handle("FREQ 5000;VOLT 0.5;FREQ?;VOLT?") == "+5.000000000000000E+03;+5.000000000000000E-01"


def test_semicolon_path_rule(emu):
    emu.handle("OUTP:LOAD INF;LOAD?")  # LOAD resolves under OUTPut: the previous header's path
    assert emu.handle("OUTP:LOAD?") == "9.9E+37"
    assert emu.handle("VOLT:OFFS 0.1;UNIT?") is not None  # UNIT under VOLTage
    emu.handle("OUTP:LOAD 50;VOLT 1")  # VOLT is not under OUTPut: strict SCPI needs ';:VOLT'
    assert errors(emu) == ['-113,"Undefined header"']
    assert emu.handle("OUTP:LOAD 50;:VOLT 1;:VOLT?") == "+1.000000000000000E+00"


def test_a_command_error_discards_the_rest_of_the_message(emu):
    assert emu.handle("BOGUS;FREQ 5000;FREQ?") is None
    assert emu.handle("FREQ?") == "+1.000000000000000E+03"


@pytest.mark.parametrize("command, code", [
    ("FREQ", -109), ("FREQ 1,2", -108), ("FREQ banana", -224), ("FREQ 1 parsec", -131), ("FREQ #1", -104),
    ("FUNC TRIANGLE", -224), ("OUTP 2", -224), ("VOLT:UNIT DBUV", -224), ("*RST 1", -108), ("FREQ:", -102),
])
def test_parameter_errors(emu, command, code):
    emu.handle(command)
    assert errors(emu)[0].startswith(f"{code},")


def test_idn_and_common_commands():
    emu = Emulator33220A(serial="MY44036372", command_delay_s=0.0, reset_delay_s=0.0)
    assert emu.handle("*IDN?") == "Agilent Technologies,33220A,MY44036372,2.02-2.02-22-2"
    assert emu.handle("*OPC?") == "1"
    assert emu.handle("*WAI;*OPC") is None
    assert emu.handle("SYST:VERS?") == "1999.0"


# ----- error queue -------------------------------------------------------------------------------

def test_error_queue_is_fifo_and_cleared_by_cls_not_rst(emu):
    emu.handle("FOO")
    emu.handle("FREQ 1e9")
    emu.handle("*RST")
    assert emu.handle(ERR) == '-113,"Undefined header"'
    assert emu.handle(ERR) == '-222,"Data out of range"'
    assert emu.handle(ERR) == NO_ERROR
    emu.handle("FOO")
    emu.handle("*CLS")
    assert emu.handle(ERR) == NO_ERROR


def test_error_queue_overflow_keeps_twenty_with_minus_350_last(emu):
    for _ in range(30):
        emu.handle("FOO")
    queue = emu.error_queue()
    assert len(queue) == ERROR_QUEUE_DEPTH
    assert queue[:-1] == [(-113, "Undefined header")] * (ERROR_QUEUE_DEPTH - 1)
    assert queue[-1] == (-350, "Queue overflow")
    assert len(errors(emu)) == ERROR_QUEUE_DEPTH


# ----- defaults, clipping and limits -------------------------------------------------------------

def test_reset_defaults(emu):
    emu.handle("FUNC SQU;:FREQ 5e5;:VOLT 2;:VOLT:OFFS 1;:OUTP:LOAD INF;:OUTP ON;:VOLT:UNIT VRMS")
    emu.handle("*RST")
    assert emu.handle("FUNC?;FREQ?;VOLT?;VOLT:OFFS?;:OUTP?;:OUTP:LOAD?;:VOLT:UNIT?") == (
        "SIN;+1.000000000000000E+03;+1.000000000000000E-01;+0.000000000000000E+00;0;"
        "+5.000000000000000E+01;VPP")


@pytest.mark.parametrize("command, query, clipped", [
    ("FREQ 25e6", "FREQ?", 20e6),
    ("FREQ 1e-9", "FREQ?", 1e-6),
    ("VOLT 12", "VOLT?", 10.0),        # 10 Vpp max into 50 Ω
    ("VOLT 0.001", "VOLT?", 0.01),
    ("VOLT:OFFS 6", "VOLT:OFFS?", 4.95),  # 5 V - 0.1 Vpp / 2
    ("OUTP:LOAD 20000", "OUTP:LOAD?", 10e3),
    ("FREQ 1e999", "FREQ?", 20e6),
])
def test_out_of_range_values_are_clipped_and_minus_222_is_queued(emu, command, query, clipped):
    emu.handle(command)
    assert float(emu.handle(query)) == pytest.approx(clipped)
    assert errors(emu) == ['-222,"Data out of range"']


def test_amplitude_is_limited_by_the_offset(emu):
    emu.handle("OUTP:LOAD INF;:VOLT:OFFS 8")
    emu.handle("VOLT 10")  # |8| + 10/2 > 10 V: clipped to 4 Vpp
    assert float(emu.handle("VOLT?")) == pytest.approx(4.0)
    assert errors(emu) == ['-222,"Data out of range"']


def test_function_change_clips_frequency_with_settings_conflict(emu):
    emu.handle("FREQ 1e6;FUNC RAMP")
    assert float(emu.handle("FREQ?")) == 200e3
    assert errors(emu) == ['-221,"Settings conflict"']


def test_dbm_needs_a_finite_load(emu):
    emu.handle("OUTP:LOAD INF;:VOLT:UNIT DBM")
    assert errors(emu) == ['-221,"Settings conflict"']
    emu.handle("OUTP:LOAD 50;:VOLT:UNIT DBM")
    assert float(emu.handle("VOLT?")) == pytest.approx(-16.0206, abs=1e-3)  # 100 mVpp sine into 50 Ω
    emu.handle("OUTP:LOAD INF")
    assert emu.handle("VOLT:UNIT?") == "VPP"


def test_min_max_def_and_inf_keywords(emu):
    emu.handle("FREQ MAX")
    assert float(emu.handle("FREQ?")) == 20e6
    assert emu.handle("FREQ? MIN") == "+1.000000000000000E-06"
    emu.handle("FREQ DEF;:VOLT MAX")
    assert float(emu.handle("FREQ?")) == 1e3 and float(emu.handle("VOLT?")) == 10.0
    emu.handle("OUTP:LOAD INFinity")
    assert emu.handle("OUTP:LOAD?") == "9.9E+37"
    assert emu.handle("OUTP:LOAD? MAX;:OUTP:LOAD? MIN") == "+1.000000000000000E+04;+1.000000000000000E+00"
    assert errors(emu) == []


# ----- OUTP:LOAD and the physical output --------------------------------------------------------

def test_output_load_rescales_the_display_but_not_the_output(emu):
    emu.handle("VOLT 1;VOLT:OFFS 0.5;:OUTP ON")
    before = emu.snapshot()
    emu.handle("OUTP:LOAD INF")
    after = emu.snapshot()
    assert float(emu.handle("VOLT?")) == pytest.approx(2.0) and float(emu.handle("VOLT:OFFS?")) == 1.0
    assert errors(emu) == []
    assert (after.terminal_vpp, after.terminal_offset_v) == (before.terminal_vpp, before.terminal_offset_v)
    assert after.terminal_vpp == pytest.approx(2.0)  # open-circuit EMF into a high-Z input


@pytest.mark.parametrize("attached, setting, terminal", [
    (math.inf, "50", 2.0), (50.0, "50", 1.0), (math.inf, "INF", 1.0), (50.0, "INF", 0.5), (1000.0, "1000", 1.0),
])
def test_terminal_voltage_follows_the_attached_load(attached, setting, terminal):
    emu = Emulator33220A(attached_load_ohm=attached, command_delay_s=0.0, reset_delay_s=0.0)
    emu.handle(f"OUTP:LOAD {setting};:VOLT 1;:OUTP ON")
    assert emu.snapshot().terminal_vpp == pytest.approx(terminal)


def test_terminal_voltage_is_zero_while_output_is_off(emu):
    emu.handle("VOLT 1")
    assert emu.snapshot().terminal_vpp == 0.0 and emu.snapshot().amplitude_vpp == 1.0


def test_apply_sine_sets_everything_and_switches_the_output_on(emu):
    emu.handle("APPL:SIN 5 KHZ,3,-1")
    assert emu.snapshot().output_on
    assert emu.handle("APPL?") == '"SIN +5.000000000000000E+03,+3.000000000000000E+00,-1.000000000000000E+00"'
    emu.handle("APPLy:SINusoid DEF,MAX,0")
    assert emu.handle("FREQ?;VOLT?") == "+1.000000000000000E+03;+1.000000000000000E+01"
    emu.handle("OUTP OFF;:APPL:SIN 1e3,bogus")
    assert errors(emu) == ['-224,"Illegal parameter value"'] and not emu.snapshot().output_on


def test_output_log_and_changed_at_use_the_clock():
    clock = SettableClock()
    emu = Emulator33220A(clock=clock, command_delay_s=0.0, reset_delay_s=0.0)
    clock.now = 101.0
    emu.handle("OUTP ON")
    clock.now = 102.0
    emu.handle("OUTP ON")  # no transition
    emu.handle("FREQ?")    # no change
    assert emu.snapshot().changed_at == 101.0
    clock.now = 103.5
    emu.handle("OUTP OFF")
    assert emu.output_log == [(101.0, True), (103.5, False)]
    assert emu.snapshot().changed_at == 103.5


def test_remote_local_state(emu):
    emu.handle("SYST:COMM:RLST REM")
    assert emu.handle("SYST:COMM:RLST?") == "REM"
    emu.handle("SYSTem:COMMunicate:RLSTate LOCal")
    assert emu.snapshot().remote_state == "LOC"


def test_commands_take_realistic_time():
    emu = Emulator33220A(command_delay_s=2e-3, reset_delay_s=40e-3)
    start = time.perf_counter()
    emu.handle("FREQ 1000;VOLT 1;FREQ?")
    middle = time.perf_counter()
    emu.handle("*RST")
    end = time.perf_counter()
    assert middle - start >= 6e-3
    assert end - middle >= 40e-3


# ----- robustness --------------------------------------------------------------------------------

_SCPI_WORDS = st.sampled_from([
    "FREQ", "FREQuency", "SOUR:", ":", ";", "?", " ", ",", "VOLT", ":OFFS", ":UNIT", "OUTP", ":LOAD", "APPL:SIN",
    "*RST", "*CLS", "*IDN?", "*OPC?", "SYST:ERR?", "MIN", "MAX", "DEF", "INF", "1e999", "-1e999", "0", "1",
    "2.5", "KHZ", "MV", "DBM", "VRMS", "FUNC", "RAMP", "\"", "\t", "\r", "\x00", "ı", "ſin", "٣",
])


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=80), st.lists(_SCPI_WORDS, max_size=25).map("".join)))
@pytest.mark.slow
def test_random_input_never_crashes_and_the_queue_stays_bounded(line):
    emu = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    for _ in range(2):
        reply = emu.handle(line)
        assert reply is None or isinstance(reply, str)
    assert len(emu.error_queue()) <= ERROR_QUEUE_DEPTH
    snap = emu.snapshot()
    assert 1e-6 <= snap.frequency_hz <= 20e6
    assert 0.0 < snap.amplitude_vpp <= 20.0 and abs(snap.offset_v) + snap.amplitude_vpp / 2 <= 10.0 + 1e-9
