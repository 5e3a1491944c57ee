"""The 33220A driver: exact protocol transcripts (PyMeasure style) and behaviour against the emulator."""

from __future__ import annotations

import math
import time

import pytest

from labrig.drivers.agilent33220a import Agilent33220A, GeneratorIdentity, amplitude_range_vpp, max_level_v
from labrig.drivers.errors import BadReply, LimitExceeded, ReadbackMismatch, SCPIError, WrongInstrument
from labrig.drivers.scpi import SCPIConnection

IDN = "Agilent Technologies,33220A,MY44012345,2.02-2.02-22-2"
NO_ERROR = '+0,"No error"'
PROBE = [("*IDN?", IDN)]


def setting(command: str) -> list[tuple[str, str | None]]:
    """A setting followed by an empty error queue."""
    return [(command, None), ("SYST:ERR?", NO_ERROR)]


PREPARE_SAFE_INF = [
    *setting("*CLS"),
    *setting("*RST"),
    *setting("OUTP OFF"), ("OUTP?", "0"),
    *setting("OUTP:LOAD INF"), ("OUTP:LOAD?", "9.9E+37"),
    *setting("FUNC SIN"), ("FUNC?", "SIN"),
    *setting("VOLT:UNIT VPP"), ("VOLT:UNIT?", "VPP"),
    *setting("VOLT:OFFS 0"), ("VOLT:OFFS?", "+0.000000000000000E+00"),
]


# ----- identity ----------------------------------------------------------------------------------

def test_open_parses_the_identity(expected_protocol):
    with expected_protocol(PROBE) as gen:
        assert gen.identity == GeneratorIdentity(manufacturer="Agilent Technologies", model="33220A",
                                                 serial="MY44012345", firmware="2.02-2.02-22-2")


def test_keysight_branded_identity_is_accepted(expected_protocol):
    with expected_protocol([("*IDN?", "Keysight Technologies,33220A,MY53000001,2.07-2.06-22-2")]) as gen:
        assert gen.identity.manufacturer == "Keysight Technologies"
        assert gen.identity.serial == "MY53000001"


@pytest.mark.parametrize("idn", [
    "Agilent Technologies,33210A,MY48000001,1.04-1.04-22-2",
    "RIGOL TECHNOLOGIES,DG1022Z,DG1ZA0000001,00.03.00",
])
def test_another_model_is_refused(fake_resource, idn):
    resource = fake_resource([("*IDN?", idn)])
    with pytest.raises(WrongInstrument) as caught:
        Agilent33220A(SCPIConnection(lambda: resource, "TCPIP0::10.0.0.5::5025::SOCKET"))
    message = str(caught.value)
    assert "not an Agilent/Keysight 33220A" in message and idn.split(",")[1] in message
    assert "\n" not in message and "resource string" in message
    resource.assert_done()


def test_garbage_identity_is_a_bad_reply(fake_resource):
    resource = fake_resource([("*IDN?", "\xde\xad\xbe\xef")])
    with pytest.raises(BadReply, match=r"\*IDN\?"):
        Agilent33220A(SCPIConnection(lambda: resource, "fake"))


# ----- exact transcripts -------------------------------------------------------------------------

def test_prepare_safe_sends_the_init_sequence_each_checked(expected_protocol):
    with expected_protocol(PROBE + PREPARE_SAFE_INF) as gen:
        gen.prepare_safe(math.inf)
        assert gen.expected_load_ohm == math.inf


def test_prepare_safe_with_a_finite_load(expected_protocol):
    pairs = [pair if pair[0] != "OUTP:LOAD INF" else ("OUTP:LOAD 1000000", None) for pair in PREPARE_SAFE_INF]
    with pytest.raises(LimitExceeded, match="outside 1–10000 Ω"), expected_protocol(PROBE) as gen:
        gen.prepare_safe(1e6)  # beyond the 10 kΩ the unit accepts: refused with nothing sent
    pairs = [pair if pair[0] != "OUTP:LOAD INF" else ("OUTP:LOAD 600", None) for pair in PREPARE_SAFE_INF]
    pairs = [pair if pair[0] != "OUTP:LOAD?" else ("OUTP:LOAD?", "+6.000000000000000E+02") for pair in pairs]
    with expected_protocol(PROBE + pairs) as gen:
        gen.prepare_safe(600)


def test_configure_sine_after_prepare_safe_sends_only_what_the_unit_does_not_hold(expected_protocol):
    pairs = PROBE + PREPARE_SAFE_INF + [
        *setting("FREQ 10000"), ("FREQ?", "+1.000000000000000E+04"),
        *setting("VOLT 2.5"), ("VOLT?", "+2.500000000000000E+00"),  # the offset read back 0 after prepare_safe
        *setting("FREQ 11000"), ("FREQ?", "+1.100000000000000E+04"),  # next step: same level, new frequency
        *setting("FREQ 11000"), ("FREQ?", "+1.100000000000000E+04"),  # the frequency is always sent
        *setting("VOLT 3"), ("VOLT?", "+3.000000000000000E+00"),
    ]
    with expected_protocol(pairs) as gen:
        gen.prepare_safe(math.inf)
        readback = gen.configure_sine(10e3, 2.5)
        assert (readback.frequency_hz, readback.amplitude_vpp, readback.offset_v) == (10e3, 2.5, 0.0)
        readback = gen.configure_sine(11e3, 2.5)
        assert (readback.frequency_hz, readback.amplitude_vpp, readback.offset_v) == (11e3, 2.5, 0.0)
        gen.configure_sine(11e3, 3.0)


def test_a_level_changed_at_the_front_panel_is_caught_before_output_on(expected_protocol):
    pairs = PROBE + PREPARE_SAFE_INF + [
        *setting("FREQ 10000"), ("FREQ?", "+1.000000000000000E+04"),
        *setting("VOLT 2.5"), ("VOLT?", "+2.500000000000000E+00"),
        ("OUTP:LOAD?;:VOLT?;:VOLT:OFFS?", "9.9E+37;+3.500000000000000E+00;+0.0E+00"),  # someone turned the knob
    ]
    with pytest.raises(ReadbackMismatch, match="amplitude reads 3.5 Vpp before OUTP ON but was set to 2.5 Vpp"), \
            expected_protocol(pairs, max_vpp=4.0) as gen:
        gen.prepare_safe(math.inf)
        gen.configure_sine(10e3, 2.5)
        gen.output_on()
    assert "OUTP ON" not in gen.protocol.written


def test_configure_sine_on_a_fresh_link_reads_what_it_needs_and_orders_offset_first(expected_protocol):
    pairs = PROBE + [
        ("OUTP:LOAD?", "+5.000000000000000E+01"),
        *setting("FUNC SIN"), ("FUNC?", "SIN"),
        *setting("FREQ 1234.5"), ("FREQ?", "+1.234500000000000E+03"),
        ("VOLT:OFFS?", "+4.000000000000000E+00"),  # 4 V now: lower it before raising the amplitude
        *setting("VOLT:OFFS 0"), ("VOLT:OFFS?", "+0.000000000000000E+00"),
        ("VOLT:UNIT?", "VPP"),
        *setting("VOLT 8"), ("VOLT?", "+8.000000000000000E+00"),
    ]
    with expected_protocol(pairs) as gen:
        gen.configure_sine(1234.5, 8.0, 0.0)


def test_frequency_read_back_that_differs_raises(expected_protocol):
    pairs = PROBE + [("FUNC?", "SIN"), *setting("FREQ 50000"), ("FREQ?", "+4.999900000000000E+04")]
    with pytest.raises(ReadbackMismatch, match="49999 Hz after setting 50000 Hz"), expected_protocol(pairs) as gen:
        gen.set_frequency(50e3)


def test_frequency_read_back_within_resolution_is_accepted(expected_protocol):
    pairs = PROBE + [("FUNC?", "SIN"), *setting("FREQ 10000.0000004"), ("FREQ?", "+1.000000000000000E+04")]
    with expected_protocol(pairs) as gen:
        assert gen.set_frequency(10000.0000004) == 10e3


def test_every_queued_error_is_drained_and_reported(expected_protocol):
    pairs = PROBE + [
        ("OUTP:LOAD?", "9.9E+37"), ("VOLT:OFFS?", "+0.0E+00"), ("VOLT:UNIT?", "VPP"),
        ("VOLT 5", None),
        ("SYST:ERR?", '-222,"Data out of range"'),
        ("SYST:ERR?", '-221,"Settings conflict"'),
        ("SYST:ERR?", NO_ERROR),
    ]
    with pytest.raises(SCPIError) as caught, expected_protocol(pairs) as gen:
        gen.set_amplitude(5.0)
    assert caught.value.errors == [(-222, "Data out of range"), (-221, "Settings conflict")]
    assert caught.value.code == -222 and caught.value.command == "VOLT 5"
    assert "\n" not in str(caught.value) and "clipped" in str(caught.value)


def test_output_load_inf_is_read_back_as_infinity(expected_protocol):
    pairs = PROBE + [*setting("OUTP:LOAD INF"), ("OUTP:LOAD?", "9.9E+37")]
    with expected_protocol(pairs) as gen:
        assert gen.set_output_load(math.inf) == math.inf


def test_output_load_that_did_not_change_raises(expected_protocol):
    pairs = PROBE + [*setting("OUTP:LOAD INF"), ("OUTP:LOAD?", "+5.000000000000000E+01")]
    with pytest.raises(ReadbackMismatch, match="50 Ω after setting INF"), expected_protocol(pairs) as gen:
        gen.set_output_load(math.inf)


def test_output_on_rechecks_load_and_levels_then_confirms(expected_protocol):
    pairs = PROBE + PREPARE_SAFE_INF + [
        ("OUTP:LOAD?;:VOLT?;:VOLT:OFFS?", "9.9E+37;+2.000000000000000E+00;+0.0E+00"),
        *setting("OUTP ON"), ("OUTP?", "1"),
    ]
    with expected_protocol(pairs, max_vpp=4.0) as gen:
        gen.prepare_safe(math.inf)
        gen.output_on()


def test_output_on_refuses_levels_above_the_ceiling_without_switching_on(expected_protocol):
    pairs = PROBE + PREPARE_SAFE_INF + [
        ("OUTP:LOAD?;:VOLT?;:VOLT:OFFS?", "9.9E+37;+6.000000000000000E+00;+0.0E+00"),
    ]
    with pytest.raises(LimitExceeded, match="6 Vpp exceeds the bench ceiling of 4 Vpp"), \
            expected_protocol(pairs, max_vpp=4.0) as gen:
        gen.prepare_safe(math.inf)
        gen.output_on()
    assert "OUTP ON" not in gen.protocol.written


def test_output_on_refuses_a_load_changed_since_prepare_safe(expected_protocol):
    pairs = PROBE + PREPARE_SAFE_INF + [("OUTP:LOAD?", "+5.000000000000000E+01")]
    with pytest.raises(ReadbackMismatch, match="prepared INF"), expected_protocol(pairs) as gen:
        gen.prepare_safe(math.inf)
        gen.output_on()


def test_local_returns_the_front_panel(expected_protocol):
    with expected_protocol(PROBE + setting("SYST:COMM:RLST LOC")) as gen:
        gen.local()


def test_context_exit_switches_off_and_closes(expected_protocol):
    pairs = PROBE + [("OUTP OFF", None), ("OUTP?", "0"), ("SYST:ERR?", NO_ERROR)]
    with expected_protocol(pairs) as gen:
        with gen:
            pass
    assert gen.protocol.closed


def test_safe_off_swallows_errors_and_reports_unconfirmed(expected_protocol):
    pairs = PROBE + [("OUTP OFF", None), ("OUTP?", "junk"), ("OUTP OFF", None), ("OUTP?", "junk")]
    with expected_protocol(pairs) as gen:
        assert gen.safe_off() is False


# ----- limits checked before anything is sent ---------------------------------------------------

@pytest.mark.parametrize("call, match", [
    (lambda g: g.configure_sine(20.5e6, 1.0), "frequency 2.05e\\+07 Hz is outside"),
    (lambda g: g.configure_sine(0.0, 1.0), "frequency 0 Hz"),
    (lambda g: g.configure_sine(10e3, 25.0), "amplitude 25 Vpp"),
    (lambda g: g.configure_sine(10e3, math.nan), "amplitude nan"),
    (lambda g: g.configure_sine(10e3, 1.0, math.inf), "offset inf"),
    (lambda g: g.set_amplitude(0.0001), "amplitude 0.0001 Vpp"),
    (lambda g: g.set_output_load(0.5), "output load 0.5 Ω"),
    (lambda g: g.set_output_load(20e3), "output load 20000 Ω"),
    (lambda g: g.set_function("triangle"), "function 'triangle'"),
    (lambda g: g.set_amplitude_unit("dbuv"), "amplitude unit"),
    (lambda g: g.prepare_safe(-50), "output load -50 Ω"),
])
def test_out_of_range_values_are_refused_with_nothing_sent(expected_protocol, call, match):
    with expected_protocol(PROBE) as gen:
        with pytest.raises(LimitExceeded, match=match) as caught:
            call(gen)
        assert gen.protocol.written == ["*IDN?"]
    assert "\n" not in str(caught.value) and "—" in str(caught.value)


@pytest.mark.parametrize("call", [
    lambda g: g.configure_sine(10e3, 4.5),
    lambda g: g.set_amplitude(4.01),
    lambda g: g.configure_sine(10e3, 3.0, 0.6),  # peak 2.1 V > ceiling/2
])
def test_the_bench_ceiling_is_enforced_before_sending(expected_protocol, call):
    with expected_protocol(PROBE, max_vpp=4.0) as gen:
        with pytest.raises(LimitExceeded, match="bench ceiling of 4 Vpp"):
            call(gen)
        assert gen.protocol.written == ["*IDN?"]


def test_load_dependent_limits_are_checked_with_the_load_read_first(expected_protocol):
    pairs = PROBE + [("OUTP:LOAD?", "+5.000000000000000E+01")]
    with expected_protocol(pairs) as gen:
        with pytest.raises(LimitExceeded, match="outside 0.01–10 Vpp into OUTP:LOAD 50 Ω"):
            gen.configure_sine(10e3, 12.0)
    pairs = PROBE + [("OUTP:LOAD?", "9.9E+37")]
    with expected_protocol(pairs) as gen:
        with pytest.raises(LimitExceeded, match=r"\|offset\| \+ Vpp/2 = 11 V exceeds 10 V into OUTP:LOAD INF"):
            gen.configure_sine(10e3, 10.0, 6.0)


@pytest.mark.parametrize("args, kwargs, match", [
    ((100e3, 7.5), dict(load_ohm=math.inf, max_vpp=8.0), None),
    ((100e3, 7.5), dict(load_ohm=50.0), None),
    ((100e3, 12.0), dict(load_ohm=50.0), "outside 0.01–10 Vpp into OUTP:LOAD 50 Ω"),
    ((100e3, 7.5), dict(load_ohm=math.inf, max_vpp=5.0), "bench ceiling of 5 Vpp"),
    ((25e6, 1.0), dict(load_ohm=math.inf), "frequency"),
    ((10e3, 1.0), dict(load_ohm=0.1), "output load 0.1 Ω"),
])
def test_validate_sine_needs_no_instrument(args, kwargs, match):
    if match is None:
        Agilent33220A.validate_sine(*args, **kwargs)
    else:
        with pytest.raises(LimitExceeded, match=match):
            Agilent33220A.validate_sine(*args, **kwargs)


def test_frequency_limit_follows_the_function(expected_protocol):
    with expected_protocol(PROBE + [("FUNC?", "RAMP")]) as gen:
        with pytest.raises(LimitExceeded, match="for the RAMP function"):
            gen.set_frequency(300e3)


def test_limit_helpers_match_the_manual():
    assert amplitude_range_vpp(50.0) == pytest.approx((0.01, 10.0))
    assert amplitude_range_vpp(math.inf) == (0.02, 20.0)
    assert max_level_v(50.0) == pytest.approx(5.0) and max_level_v(math.inf) == 10.0


# ----- against the emulator over real pyvisa ----------------------------------------------------

def test_full_session_against_the_emulator(generator, emulator):
    generator.prepare_safe(math.inf)
    readback = generator.configure_sine(35e3, 3.0)
    assert readback.frequency_hz == 35e3 and readback.amplitude_vpp == pytest.approx(3.0)
    generator.output_on()
    snap = emulator.snapshot()
    assert snap.output_on and snap.function == "SIN" and snap.frequency_hz == 35e3
    assert snap.load_ohm == math.inf and snap.terminal_vpp == pytest.approx(3.0)  # high-Z input, LOAD INF
    generator.output_off()
    assert emulator.snapshot().output_on is False
    generator.local()
    assert emulator.snapshot().remote_state == "LOC"


def test_leaving_load_at_50_ohm_doubles_the_real_voltage(generator, emulator):
    generator.prepare_safe(50.0)  # wrong for a high-Z amplifier input: the hazard the driver exposes
    generator.configure_sine(10e3, 1.0)
    generator.output_on()
    assert emulator.snapshot().terminal_vpp == pytest.approx(2.0)
    assert generator.safe_off() is True


def test_emulator_clipping_surfaces_as_scpi_error(generator, emulator):
    generator.prepare_safe(math.inf)
    with pytest.raises(SCPIError) as caught:
        generator.connection.write("FREQ 3E7")  # bypasses the driver's own check
    assert caught.value.code == -222
    assert generator.frequency() == 20e6  # clipped, as the real unit does
    assert emulator.error_queue() == []


def test_context_manager_leaves_output_off(server, emulator):
    with Agilent33220A.open(server.resource, timeout_s=0.3) as gen:
        gen.prepare_safe(math.inf)
        gen.configure_sine(20e3, 1.0)
        gen.output_on()
        assert emulator.snapshot().output_on
    assert emulator.snapshot().output_on is False


# ----- drive–camera synchronisation: Sync output, bursts, triggers -------------------------------

def test_configure_burst_transcript_is_checked_and_ends_with_opc(expected_protocol):
    pairs = PROBE + [
        *setting("UNIT:ANGL DEG"), *setting("TRIG:SOUR BUS"), *setting("BURS:MODE TRIG"),
        *setting("BURS:NCYC 200"), *setting("BURS:PHAS 0"), *setting("TRIG:DEL 0"), *setting("OUTP:SYNC ON"),
        *setting("BURS:STAT ON"), ("*OPC?", "1"),
        *setting("*TRG"),
    ]
    with expected_protocol(pairs) as gen:
        gen.configure_burst(200, trigger="bus")
        gen.trigger()


def test_internal_bursts_need_a_period_that_fits_the_cycles(expected_protocol):
    with expected_protocol(PROBE) as gen:
        with pytest.raises(LimitExceeded, match="needs period_s"):
            gen.configure_burst(10, trigger="IMM")
        with pytest.raises(LimitExceeded, match="cannot be triggered internally"):
            gen.configure_burst(math.inf, trigger="IMM", period_s=1.0)
    with expected_protocol(PROBE + [("FREQ?", "+1.000000000000000E+03")]) as gen:
        with pytest.raises(LimitExceeded, match="shorter than 100 cycles need"):
            gen.configure_burst(100, trigger="IMM", period_s=0.05)
        assert gen.protocol.written == ["*IDN?", "FREQ?"]  # a query, no setting


@pytest.mark.parametrize("kwargs, match", [
    (dict(cycles=0), "burst count 0"), (dict(cycles=2.5), "not a whole number"),
    (dict(cycles=60000), "outside 1–50000"), (dict(mode="ONCE"), "burst mode 'ONCE'"),
    (dict(trigger="TIMER"), "trigger source 'TIMER'"), (dict(phase_deg=400), "burst phase 400"),
    (dict(delay_s=-1), "trigger delay -1"), (dict(sync="yes"), "True or False"),
])
def test_burst_values_are_validated_before_anything_is_sent(expected_protocol, kwargs, match):
    with expected_protocol(PROBE) as gen:
        with pytest.raises(LimitExceeded, match=match):
            gen.configure_burst(**kwargs)
        assert gen.protocol.written == ["*IDN?"]


def test_controls_read_and_write(expected_protocol):
    pairs = PROBE + [*setting("OUTP:SYNC OFF"), ("OUTP:SYNC?", "0"), ("BURS:NCYC?", "9.9E+37"),
                     *setting("TRIG:SOUR EXT"), ("TRIG:SOUR?", "EXT"), ("BURS:MODE?", "junk!")]
    with expected_protocol(pairs) as gen:
        gen.sync_output = False
        assert gen.sync_output is False
        assert gen.burst_cycles == math.inf
        gen.trigger_source = "external"
        assert gen.trigger_source == "EXT"
        with pytest.raises(BadReply, match="not a valid burst_mode"):
            _ = gen.burst_mode


def test_n_cycle_bus_burst_against_the_emulator(generator, emulator):
    generator.prepare_safe(math.inf)
    generator.configure_sine(10e3, 1.0)
    generator.configure_burst(500, trigger="BUS")  # 50 ms per trigger
    generator.output_on()
    generator.trigger()
    generator.wait_complete()  # *OPC? returns once the burst is over
    kinds = [event.kind for event in emulator.timeline]
    assert kinds[-4:] == ["output_on", "trigger", "burst_start", "burst_end"]
    start, end = emulator.timeline[-2].t, emulator.timeline[-1].t
    assert end - start == pytest.approx(0.05)
    assert emulator.carrying(start, end) == pytest.approx(1.0)
    generator.burst_off()
    assert emulator.snapshot().mode == "CONT"
    assert generator.safe_off() is True


def test_a_trigger_the_unit_ignores_is_an_scpi_error(generator):
    generator.prepare_safe(math.inf)  # *RST: trigger source IMM
    with pytest.raises(SCPIError) as caught:
        generator.trigger()
    assert caught.value.code == -211


def test_gated_burst_against_the_emulator(generator, emulator):
    generator.prepare_safe(math.inf)
    generator.configure_burst(mode="GAT", trigger="EXT")
    generator.output_on()
    emulator.set_gate(True)
    emulator.set_gate(False)
    time.sleep(0.01)  # the cycle under way (1 ms at the default 1 kHz) is completed
    assert [e.kind for e in emulator.timeline][-2:] == ["burst_start", "burst_end"]
    assert generator.safe_off() is True
