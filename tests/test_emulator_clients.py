"""The emulator served on loopback, driven by clients labrig did not write: a plain pyvisa script and
PyMeasure's Agilent33220A driver; and the server's rules (one controller, line cap, threads pruned)."""

from __future__ import annotations

import socket
import time

import pytest
import pyvisa

from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import MAX_LINE_BYTES, SCPIServer


@pytest.fixture
def served():
    emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    with SCPIServer(emulator) as server:
        yield emulator, server


def open_plain(resource: str):
    """What a user's own script does: pyvisa-py, LF terminations, nothing of labrig."""
    manager = pyvisa.ResourceManager("@py")
    instrument = manager.open_resource(resource, read_termination="\n", write_termination="\n", timeout=2000)
    return manager, instrument


def drain(instrument) -> list[str]:
    errors = []
    while not (reply := instrument.query("SYST:ERR?")).startswith("+0"):
        errors.append(reply)
    return errors


def test_a_generic_pyvisa_script_burst_sweep_and_apply_every_shape(served):
    emulator, server = served
    manager, gen = open_plain(server.resource)
    try:
        assert gen.query("*IDN?").startswith("Agilent Technologies,33220A,")
        gen.write("*RST;*CLS")
        for shape in ("SIN", "SQU", "RAMP", "PULS", "NOIS", "DC", "USER"):
            gen.write(f"APPL:{shape} 2 KHZ,1 VPP,0.1 V")
            assert gen.query("FUNC?") == shape
        gen.write("APPL:SIN 1 KHZ,1 VRMS,0")
        shape, values = gen.query("APPL?").strip('"').split(" ")
        assert shape == "SIN" and [float(v) for v in values.split(",")] == pytest.approx([1e3, 2.8284, 0], abs=1e-3)
        # burst: 5 cycles per bus trigger, synchronised with *OPC?
        gen.write("TRIG:SOUR BUS;:BURS:MODE TRIG;NCYC 5;PHAS 0;STAT ON;:OUTP:SYNC ON")
        assert gen.query("*OPC?") == "1"
        gen.write("*TRG")
        assert gen.query("*OPC?") == "1"
        assert [e.kind for e in emulator.timeline][-3:] == ["trigger", "burst_start", "burst_end"]
        # sweep: 100 Hz to 10 kHz, logarithmic, 0.5 s
        gen.write("BURS:STAT OFF;:FREQ:STAR 100;STOP 10 KHZ;:SWE:SPAC LOG;TIME 0.5;STAT ON")
        assert gen.query("SWE:STAT?;:FREQ:STAR?;STOP?") == (
            "1;+1.000000000000000E+02;+1.000000000000000E+04")
        gen.write("SWE:STAT OFF;:OUTP OFF")
        assert drain(gen) == []
    finally:
        gen.close()
        manager.close()
    assert emulator.error_queue() == []


@pytest.mark.filterwarnings("ignore:It is not known whether this device support SCPI:FutureWarning")
def test_pymeasure_agilent33220a_against_the_emulator(served):
    agilent = pytest.importorskip("pymeasure.instruments.agilent", reason="PyMeasure is in the test extra")
    emulator, server = served
    gen = agilent.Agilent33220A(server.resource, read_termination="\n", write_termination="\n", timeout=2000)
    try:
        assert gen.id.startswith("Agilent Technologies,33220A")
        gen.reset()
        gen.clear()
        values = {
            "shape": "SQU", "frequency": 4.7e3, "amplitude": 1.0, "amplitude_unit": "VPP", "offset": 0.1,
            "voltage_high": 0.8, "voltage_low": -0.6, "square_dutycycle": 40, "ramp_symmetry": 30,
            "pulse_period": 1e-3, "pulse_hold": "WIDT", "pulse_width": 1e-4, "pulse_dutycycle": 20,
            "pulse_transition": 1e-8, "trigger_source": "BUS", "burst_state": True, "burst_mode": "TRIGGERED",
            "burst_ncycles": 10, "trigger_state": True, "beeper_state": False, "output": True,
        }
        for name, value in values.items():
            setattr(gen, name, value)
            assert gen.check_errors() == [], f"PyMeasure's {name} = {value!r} was refused"
        read = {name: getattr(gen, name) for name in values}
        assert read["burst_ncycles"] == 10 and read["burst_state"] is True and read["output"] is True
        assert read["pulse_dutycycle"] == pytest.approx(20) and read["voltage_low"] == pytest.approx(-0.6)
        gen.trigger()
        gen.wait_for_trigger(timeout=5)
        gen.beep()
        gen.remote_local_state = "LOCAL"
        assert gen.complete == "1" and int(gen.status) >= 0 and gen.options == "0"
        assert gen.check_errors() == []
    finally:
        gen.shutdown()
    assert emulator.error_queue() == [] and emulator.snapshot().remote_state == "LOC"


def _raw(server: SCPIServer) -> socket.socket:
    sock = socket.create_connection((server.host, server.port), timeout=20)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def _ask(sock: socket.socket, message: str) -> str:
    sock.sendall(message.encode() + b"\n")
    reply = b""
    while not reply.endswith(b"\n"):
        reply += sock.recv(4096)
    return reply.decode().strip()


def test_a_second_client_is_read_only_while_the_first_controls(served):
    emulator, server = served
    with _raw(server) as first, _raw(server) as second:
        assert _ask(first, "*IDN?").startswith("Agilent")
        assert _ask(second, "OUTP ON;:OUTP?") == "0"
        assert _ask(second, "SYST:ERR?") == '-203,"Command protected"'
        assert not emulator.snapshot().output_on
        assert _ask(first, "SYST:ERR?") == '+0,"No error"'  # the controller's queue is its own
        _ask(first, "OUTP ON;:OUTP?")
        assert _ask(second, "OUTP OFF;:OUTP?") == "0"  # an emergency stop from anywhere is obeyed
    with _raw(server) as third:  # the controller left: the next client takes over
        assert _ask(third, "OUTP ON;:OUTP?") == "1"


def test_an_overlong_line_is_discarded_with_too_much_data(served):
    emulator, server = served
    with _raw(server) as sock:
        sock.sendall(b"DISP:TEXT \"" + b"x" * (MAX_LINE_BYTES + 10) + b"\"\n")
        assert _ask(sock, "SYST:ERR?") == '-223,"Too much data"'
        assert _ask(sock, "FREQ?") == "+1.000000000000000E+03"  # the link still works


def test_a_long_message_in_many_small_packets_arrives_whole(served):
    _, server = served  # how the time scales with the length: bench/emulator_server.py
    line = b"DATA VOLATILE" + b", 0.5" * 65_536 + b"\n"
    with _raw(server) as sock:
        for start in range(0, len(line), 1000):
            sock.sendall(line[start:start + 1000])
        assert _ask(sock, "DATA:ATTR:POIN? VOLATILE") == "+65536"


def test_finished_connection_threads_are_pruned(served):
    _, server = served
    for _ in range(30):
        with _raw(server) as sock:
            _ask(sock, "*IDN?")
    deadline = time.monotonic() + 5
    while server.thread_count > 3 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.thread_count <= 3  # the accept thread and at most a closing connection or two


def test_a_binary_block_with_line_feeds_inside_arrives_whole(served):
    import struct
    emulator, server = served
    codes = [10, 2620, -8191, 8191, 59, 34, 44, 0]  # 2620 = 0x0A3C: an LF byte; 59 ';', 34 '"', 44 ','
    payload = struct.pack(">" + "h" * len(codes), *codes)
    assert b"\n" in payload and b";" in payload
    block = b"#2" + str(len(payload)).encode() + payload
    with _raw(server) as sock:
        sock.sendall(b"DATA:DAC VOLATILE, " + block[:5])
        time.sleep(0.05)  # split mid-block, as TCP may deliver it
        sock.sendall(block[5:] + b"\n")
        assert _ask(sock, "DATA:ATTR:POIN? VOLATILE") == f"+{len(codes)}"
        assert _ask(sock, "SYST:ERR?") == '+0,"No error"'
    assert emulator.arb.volatile == tuple(code / 8191 for code in codes)


# ----- other people's drivers over every link a 33220A has ------------------------------------------------


@pytest.fixture(params=["socket", "vxi11", "usb"])
def served_link(request):
    """The emulator on a raw SCPI socket, VXI-11 (portmapper-free form) or USBTMC (emulated pyusb bus)."""
    from labrig.drivers.sim.links import serve

    if request.param == "usb":
        pytest.importorskip("usb", reason="pyusb is in the test extra")
    emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    link = serve(emulator, request.param)
    link.start()
    try:
        yield request.param, emulator, link
    finally:
        link.stop()


@pytest.mark.filterwarnings("ignore:It is not known whether this device support SCPI:FutureWarning")
@pytest.mark.filterwarnings("ignore:.*hislip resource discovery:UserWarning")
def test_pymeasure_over_each_link_identifies_drives_and_switches_off(served_link):
    """PyMeasure's Agilent33220A: id, reset, clear, shape, frequency, amplitude, offset, output on, errors,
    output off and shutdown, each checked against the emulator's real state."""
    agilent = pytest.importorskip("pymeasure.instruments.agilent", reason="PyMeasure is in the test extra")
    kind, emulator, link = served_link
    gen = agilent.Agilent33220A(link.resource, read_termination="\n", write_termination="\n", timeout=2000)
    try:
        assert gen.id.startswith("Agilent Technologies,33220A")
        gen.reset()
        gen.clear()
        gen.shape = "SIN"
        gen.frequency = 31e3
        gen.amplitude = 1.2
        gen.offset = 0.1
        gen.output = True
        assert gen.check_errors() == []
        snap = emulator.snapshot()
        assert snap.output_on and snap.function == "SIN" and snap.frequency_hz == 31e3
        assert gen.frequency == pytest.approx(31e3) and gen.amplitude == pytest.approx(1.2)
        gen.output = False
        assert gen.output is False and not emulator.snapshot().output_on
    finally:
        gen.shutdown()
    assert not emulator.snapshot().output_on and emulator.error_queue() == []


@pytest.mark.filterwarnings("ignore:.*hislip resource discovery:UserWarning")
def test_instrumentkit_over_each_link_with_its_own_bugs_named(served_link, monkeypatch):
    """InstrumentKit's Agilent33220a (0.6.0, the last release). It imports the old `visa` module name, so a
    shim maps it to pyvisa; it opens resources without a read termination, which works over VXI-11 and USB
    (their END marks the reply) but times out on a raw socket (the shim sets LF there). What works: name,
    reset, clear, frequency, amplitude, offset, duty cycle and ramp symmetry settings, output polarity,
    sync, load and output ON/OFF. InstrumentKit's own bugs, asserted as they are: `function = ...` sends
    `FUNC:SIN` (an undefined header, -113, see docs/instruments.md), and `duty_cycle`, `ramp_symmetry`,
    `load_resistance` and `output` read back with int()/ON-OFF parsers that a 33220A's NR3 and 0/1 replies
    break (`output` reads False while the output is on)."""
    import sys

    import pyvisa

    monkeypatch.setitem(sys.modules, "visa", sys.modules.get("visa", pyvisa))
    ik = pytest.importorskip("instruments", reason="InstrumentKit 0.6.0 does not install on Python 3.11 with "
                                                   "its pinned dependencies; pip install --no-deps it to run this")
    pq = pytest.importorskip("quantities")
    kind, emulator, link = served_link
    gen = ik.agilent.Agilent33220a.open_visa(link.resource)
    if kind == "socket":
        gen._file._conn.read_termination = "\n"  # InstrumentKit leaves it unset (a socket has no END)
    try:
        assert gen.name.startswith("Agilent Technologies,33220A")
        gen.reset()
        gen.clear()
        gen.frequency = 12.5 * pq.kHz
        gen.amplitude = (1.5, gen.VoltageMode.peak_to_peak)
        gen.offset = 0.2 * pq.V
        assert float(gen.frequency.magnitude) == pytest.approx(12.5e3)
        assert float(gen.amplitude[0]) == pytest.approx(1.5) and float(gen.offset.magnitude) == pytest.approx(0.2)
        gen.function = gen.Function.square  # InstrumentKit sends FUNC:SQU (colon form)
        assert gen.query("*OPC?").strip() == "1"  # a socket write returns before the unit has executed it
        assert emulator.error_queue() == [(-113, "Undefined header")] and emulator.snapshot().function == "SIN"
        emulator.handle("*CLS;:FUNC SQU")
        gen.duty_cycle = 40
        gen.output_sync = True
        gen.output_polarity = gen.OutputPolarity.inverted
        gen.load_resistance = 1000 * pq.ohm
        assert gen.output_polarity == gen.OutputPolarity.inverted
        with pytest.raises(ValueError):
            _ = gen.duty_cycle  # int('+4.000000000000000E+01')
        with pytest.raises(ValueError):
            _ = gen.load_resistance  # int() of an NR3 reply
        gen.output = True
        assert gen.output is False  # compares the reply with "ON"; the 33220A answers 1: reads OFF while ON
        assert emulator.snapshot().output_on
        gen.output = False
        assert gen.query("*OPC?").strip() == "1"
        assert not emulator.snapshot().output_on
        snap = emulator.snapshot()
        assert snap.load_ohm == 1000 and emulator.handle("FUNC:SQU:DCYC?") == "+4.000000000000000E+01"
        assert emulator.error_queue() == []
    finally:
        gen._file._conn.close()
