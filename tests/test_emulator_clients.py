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
