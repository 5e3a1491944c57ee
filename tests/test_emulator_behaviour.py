"""What the emulated output does: bursts, triggers, gating, sweep/modulation, carrying() and the timeline;
plus the status system, state storage, query errors and level rules of the 33220A."""

from __future__ import annotations

import math

import pytest
from emulator_helpers import SettableClock

from labrig.drivers.sim.e33220a import Emulator33220A, TimelineEvent


@pytest.fixture
def clock() -> SettableClock:
    return SettableClock(10.0)


@pytest.fixture
def emu(clock: SettableClock) -> Emulator33220A:
    emulator = Emulator33220A(clock=clock, command_delay_s=0.0, reset_delay_s=0.0)
    emulator.sleep = lambda s: setattr(clock, "now", clock.now + s)  # *OPC? waits on the fake clock
    return emulator


def kinds(emu: Emulator33220A) -> list[str]:
    return [event.kind for event in emu.timeline]


def test_continuous_output_carries_only_while_on(emu, clock):
    emu.handle("OUTP:LOAD INF;:FREQ 1000;:VOLT 1;:OUTP ON")
    clock.now = 12.0
    emu.handle("OUTP OFF")
    assert emu.carrying(10.0, 12.0) == pytest.approx(1.0)
    assert emu.carrying(11.0, 13.0) == pytest.approx(0.5)
    assert emu.carrying(12.5, 14.0) == 0.0
    assert emu.timeline == [TimelineEvent(10.0, "output_on", ""), TimelineEvent(12.0, "output_off", "")]


def test_bus_triggered_n_cycle_burst(emu, clock):
    emu.handle("FREQ 1000;:TRIG:SOUR BUS;:BURS:MODE TRIG;NCYC 100;:BURS:STAT ON;:OUTP ON")
    assert emu.error_queue() == []
    assert emu.carrying(10.0, 11.0) == 0.0  # armed, waiting for a trigger
    clock.now = 11.0
    emu.handle("*TRG")
    assert emu.carrying(11.0, 11.1) == pytest.approx(1.0)  # 100 cycles at 1 kHz = 0.1 s
    assert emu.carrying(11.0, 11.2) == pytest.approx(0.5)
    clock.now = 11.05
    emu.handle("*TRG")  # ignored: a burst is under way
    clock.now = 12.0
    assert kinds(emu) == ["output_on", "trigger", "burst_start", "trigger", "burst_end"]
    burst_end = emu.timeline[-1]
    assert burst_end.t == pytest.approx(11.1)


def test_opc_query_waits_for_the_burst_to_end(emu, clock):
    emu.handle("FREQ 1000;:BURS:NCYC 500;:TRIG:SOUR BUS;:BURS:STAT ON;:OUTP ON")
    assert emu.handle("*TRG;*OPC?") == "1"
    assert clock.now == pytest.approx(10.5)


def test_internally_triggered_bursts_repeat_with_the_burst_period(emu):
    emu.handle("FREQ 1000;:BURS:NCYC 2;INT:PER 0.01;:BURS:STAT ON;:OUTP ON")
    assert emu.carrying(10.0, 10.1) == pytest.approx(0.2)  # 2 ms on in every 10 ms
    assert emu.carrying(10.0, 10.002) == pytest.approx(1.0)
    assert emu.carrying(10.004, 10.009) == 0.0


def test_external_trigger_with_delay(emu, clock):
    emu.handle("FREQ 1000;:BURS:NCYC 10;:TRIG:SOUR EXT;DEL 0.5;:BURS:STAT ON;:OUTP ON")
    clock.now = 11.0
    assert emu.external_trigger() is True
    assert emu.carrying(11.0, 11.5) == 0.0 and emu.carrying(11.5, 11.51) == pytest.approx(1.0)


def test_gated_burst_follows_the_gate_and_completes_the_cycle(emu, clock):
    emu.handle("FREQ 100;:BURS:MODE GAT;:BURS:STAT ON;:OUTP ON")
    clock.now = 11.0
    emu.set_gate(True)
    clock.now = 11.015  # 1.5 cycles at 100 Hz: the second cycle is completed
    emu.set_gate(False)
    assert emu.carrying(11.0, 11.02) == pytest.approx(1.0)
    assert emu.carrying(11.02, 11.1) == 0.0
    clock.now = 12.0
    assert kinds(emu)[-2:] == ["burst_start", "burst_end"]


def test_sweep_and_modulation_do_not_carry_the_programmed_sine(emu):
    emu.handle("OUTP ON;:SWE:STAT ON")
    assert emu.carrying(10.0, 11.0) == 0.0
    emu.handle("SWE:STAT OFF;:AM:STAT ON")
    assert emu.snapshot().mode == "AM" and emu.handle("SWE:STAT?") == "0"
    emu.handle("AM:STAT OFF")
    assert emu.carrying(10.0, 11.0) == pytest.approx(1.0)


def test_only_one_mode_at_a_time_and_not_on_every_function(emu):
    emu.handle("BURS:STAT ON;:FM:STAT ON")
    assert emu.handle("BURS:STAT?;:FM:STAT?") == "0;1"
    emu.handle("FUNC DC;:AM:STAT ON")
    assert [code for code, _ in emu.error_queue()] == [-221, -221]  # FM dropped by DC, AM refused


def test_reset_is_on_the_timeline_and_output_goes_off(emu):
    emu.handle("OUTP ON;*RST")
    assert kinds(emu) == ["output_on", "output_off", "reset"]
    assert not emu.snapshot().output_on


def test_infinite_burst_needs_an_external_or_bus_trigger(emu):
    emu.handle("BURS:NCYC INF")  # with TRIG:SOUR IMM: the largest count instead, and a period to fit it
    assert emu.handle("BURS:NCYC?") == "+50000"
    assert emu.error_queue() == [(-221, "Settings conflict")] * 2
    emu.handle("*CLS;:TRIG:SOUR BUS;:BURS:NCYC INF")
    assert emu.handle("BURS:NCYC?") == "9.9E+37" and emu.error_queue() == []


def test_too_short_burst_period_is_lengthened(emu):
    emu.handle("FREQ 1000;:BURS:INT:PER 0.01;:BURS:NCYC 20")
    assert float(emu.handle("BURS:INT:PER?")) == pytest.approx(0.02 + 200e-9)
    assert emu.error_queue() == [(-221, "Settings conflict")]


# ----- levels --------------------------------------------------------------------------------------

def test_dc_offset_is_limited_by_vmax_only(emu):
    emu.handle("FUNC DC;:VOLT:OFFS 5")
    assert float(emu.handle("VOLT:OFFS?")) == 5.0 and emu.error_queue() == []
    emu.handle("VOLT:OFFS 5.5")
    assert float(emu.handle("VOLT:OFFS?")) == 5.0 and emu.error_queue() == [(-222, "Data out of range")]


def test_levels_are_rounded_to_four_digits(emu):
    emu.handle("VOLT 1.23456;:VOLT:OFFS 0.123456")
    assert float(emu.handle("VOLT?")) == 1.235 and float(emu.handle("VOLT:OFFS?")) == 0.1235


@pytest.mark.parametrize("command, vpp", [("VOLT 1 VRMS", 2 * math.sqrt(2)), ("VOLT 100 MVPP", 0.1),
                                          ("VOLT 10 DBM", 2 * math.sqrt(2) * math.sqrt(0.5))])
def test_unit_suffixes_on_levels(emu, command, vpp):
    emu.handle(command)
    assert emu.snapshot().amplitude_vpp == pytest.approx(vpp, rel=1e-3)
    assert emu.handle("VOLT:UNIT?") == "VPP" and emu.error_queue() == []


def test_high_and_low_levels_set_amplitude_and_offset(emu):
    emu.handle("VOLT:HIGH 2;:VOLT:LOW -1")
    assert emu.handle("VOLT?;VOLT:OFFS?") == "+3.000000000000000E+00;+5.000000000000000E-01"


@pytest.mark.parametrize("shape", ["SIN", "SQU", "RAMP", "PULS", "NOIS", "DC", "USER"])
def test_apply_every_shape(emu, shape):
    emu.handle("BURS:STAT ON;:TRIG:SOUR BUS")
    emu.handle(f"APPL:{shape} 1000,1,0.25")
    assert emu.error_queue() == []
    assert emu.handle("FUNC?") == shape and emu.snapshot().output_on
    assert emu.handle("BURS:STAT?;:TRIG:SOUR?") == "0;IMM"  # APPLy returns to continuous output


# ----- status system, storage, query errors -------------------------------------------------------

def test_status_byte_and_standard_event_register(emu):
    assert int(emu.handle("*ESR?")) == 128  # power on
    emu.handle("*ESE 60;*SRE 32;FOO")
    stb = int(emu.handle("*STB?"))
    assert stb & 4 and stb & 32 and stb & 64  # error queue, standard event summary, master summary
    assert int(emu.handle("*ESR?")) == 32  # command error, read and cleared
    emu.handle("*OPC")
    assert int(emu.handle("*ESR?")) == 1
    emu.handle("*CLS")
    assert int(emu.handle("*STB?")) == 0


def test_save_and_recall_state(emu):
    emu.handle("FREQ 5000;:VOLT 2;*SAV 1;*RST")
    assert float(emu.handle("FREQ?")) == 1e3
    emu.handle("*RCL 1")
    assert float(emu.handle("FREQ?")) == 5e3 and float(emu.handle("VOLT?")) == 2.0
    emu.handle("*RCL 4")
    assert emu.error_queue() == [(810, "State has not been stored")]


def test_query_interrupted_and_unterminated_on_a_bus():
    emu = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    bus = emu.session()
    bus.write("FREQ?")
    bus.write("VOLT?")  # the FREQ? reply was never read
    assert bus.read() == "+1.000000000000000E-01"
    assert bus.read() is None  # nothing asked
    assert emu.error_queue() == [(-410, "Query INTERRUPTED"), (-420, "Query UNTERMINATED")]


def test_a_read_only_session_cannot_change_anything():
    emu = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    observer = emu.session(controller=False)
    assert observer.handle("OUTP ON;:OUTP?") == "0"  # -203 is an execution error: the query still runs
    assert not emu.snapshot().output_on
    assert observer.handle("SYST:ERR?") == '-203,"Command protected"'
    assert observer.handle("FREQ?") == "+1.000000000000000E+03"
    assert emu.error_queue() == []  # the controller's queue is untouched


def test_arbitrary_waveform_memory(emu):
    emu.handle("DATA VOLATILE, 0, 0.5, 1, 0.5, 0, -0.5, -1, -0.5")
    emu.handle("DATA:COPY PULSE_A;:FUNC:USER PULSE_A;:FUNC USER")
    assert emu.handle("DATA:NVOL:CAT?") == '"PULSE_A"' and emu.handle("FUNC:USER?") == "PULSE_A"
    assert emu.handle("DATA:ATTR:POIN? PULSE_A") == "+8"
    emu.handle("DATA:DEL PULSE_A")
    assert emu.error_queue() == [(787, "Not able to delete the currently selected active arb waveform")]
    for name in ("A1", "A2", "A3"):
        emu.handle(f"DATA:COPY {name}")
    emu.handle("DATA:COPY A4")
    assert emu.error_queue()[-1][0] == 781  # four non-volatile slots
