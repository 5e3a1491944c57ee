"""USBTMC end to end: the emulator behind an emulated USB device (a pyusb backend installed as pyusb's
default), reached as `USB0::0x0957::0x0407::<serial>::INSTR` through pyvisa-py's own USB and USBTMC code
(device matching by VID/PID/serial, string descriptors, GET_CAPABILITIES, REN_CONTROL, bTag framing, EOM,
abort after a timeout) and through labrig's driver, sim world and `labrig safe`.  Nothing of pyvisa is
mocked; pyusb's device lookup is the only seam."""

from __future__ import annotations

import math
import struct
import time

import pytest
import pyvisa
import usb.core
import usb.util
from pyvisa import constants
from transport_helpers import sim_sweep_over

from labrig.drivers.agilent33220a import Agilent33220A
from labrig.drivers.errors import ConnectionFailed, DriverError
from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.pyusb_backend import AGILENT_VID, PRODUCT_33220A, EmulatedUSB
from labrig.drivers.sim.usbtmc_device import HEADER, MsgID, Request, Status

SERIAL = "MY44054321"
pytestmark = pytest.mark.filterwarnings("ignore:.*hislip resource discovery:UserWarning")


@pytest.fixture
def usb_unit():
    emulator = Emulator33220A(serial=SERIAL, command_delay_s=0.0, reset_delay_s=0.0)
    bus = EmulatedUSB()
    device = bus.add(emulator, SERIAL)
    with bus.installed():
        yield emulator, device


def open_plain(resource: str, timeout_ms: int = 1000):
    manager = pyvisa.ResourceManager("@py")
    return manager, manager.open_resource(resource, read_termination="\n", write_termination="\n",
                                          timeout=timeout_ms)


def one_line(error: DriverError) -> str:
    message = str(error)
    assert "\n" not in message and " — " in message and len(message) < 400
    return message


def test_pyvisa_py_finds_and_identifies_the_usb_unit(usb_unit):
    emulator, device = usb_unit
    manager, gen = open_plain(device.resource)
    try:
        assert f"USB0::{AGILENT_VID}::{PRODUCT_33220A}::{SERIAL}::0::INSTR" in manager.list_resources()
        assert gen.query("*IDN?") == f"Agilent Technologies,33220A,{SERIAL},2.02-2.02-22-2"
        # a message far longer than a 64-byte packet: many Bulk-OUT transfers, EOM on the last only
        gen.write("DATA VOLATILE," + ",".join(f"{math.sin(i / 10):.4f}" for i in range(1000)))
        assert gen.query("DATA:ATTR:POIN? VOLATILE") == "+1000"
        assert gen.query("FREQ 12345.678;:FREQ?;:SYST:ERR?") == '+1.234567800000000E+04;+0,"No error"'
        assert device.function.remote_enabled  # pyvisa-py sent REN_CONTROL (offered by GET_CAPABILITIES)
        assert device.function.protocol_errors == 0
    finally:
        gen.close()
        manager.close()


def test_usbtmc_framing_rules_are_enforced(usb_unit):
    """Straight through pyusb: a wrong bTagInverse stalls, a request answers with its own bTag and EOM."""
    _, device = usb_unit
    dev = usb.core.find(idVendor=AGILENT_VID, idProduct=PRODUCT_33220A)
    assert dev is not None and dev.serial_number == SERIAL and dev.manufacturer == "Agilent Technologies"
    message = b"*IDN?\n"
    bad = struct.pack("<BBBxIB3x", MsgID.DEV_DEP_MSG_OUT, 5, 0x00, len(message), 1) + message + b"\0\0"
    with pytest.raises(usb.core.USBError):
        dev.write(0x02, bad)
    good = HEADER.pack(MsgID.DEV_DEP_MSG_OUT, 6, ~6 & 0xFF, len(message), 1) + message + b"\0\0"
    dev.write(0x02, good)
    dev.write(0x02, HEADER.pack(MsgID.REQUEST_DEV_DEP_MSG_IN, 7, ~7 & 0xFF, 10, 0))  # only 10 bytes, please
    first = bytes(dev.read(0x86, 64, 1000))
    msg_id, btag, inverse, size, attributes = HEADER.unpack_from(first)
    assert (msg_id, btag, inverse, size, attributes & 1) == (2, 7, 0xF8, 10, 0)  # no EOM: more to come
    assert first[12:22] == b"Agilent Te"
    dev.write(0x02, HEADER.pack(MsgID.REQUEST_DEV_DEP_MSG_IN, 8, ~8 & 0xFF, 1024, 0))
    rest = bytes(dev.read(0x86, 1024, 1000))
    _, btag, _, size, attributes = HEADER.unpack_from(rest)
    assert btag == 8 and attributes & 1 == 1 and rest[12:12 + size].endswith(b"\n")
    assert len(rest) % 4 == 0  # padded to a multiple of 4
    assert device.function.protocol_errors == 1


def test_device_clear_and_status_byte_on_the_control_endpoint(usb_unit):
    """pyvisa-py 0.8.1 implements neither viClear nor viReadSTB for USB INSTR (it returns NSUP_OPER), so
    INITIATE_CLEAR/CHECK_CLEAR_STATUS and READ_STATUS_BYTE go through the pyusb device pyvisa-py opened;
    the status byte arrives on the Interrupt-IN endpoint as USB488 requires (and Linux's usbtmc waits for)."""
    emulator, device = usb_unit
    manager, gen = open_plain(device.resource)
    try:
        with pytest.raises(pyvisa.VisaIOError) as caught:
            gen.clear()
        assert caught.value.error_code == constants.StatusCode.error_nonsupported_operation
        dev = gen.visalib.sessions[gen.session].interface.usb_dev
        class_in = usb.util.build_request_type(usb.util.CTRL_IN, usb.util.CTRL_TYPE_CLASS,
                                               usb.util.CTRL_RECIPIENT_INTERFACE)
        gen.write("NO:SUCH:HEADER")  # queues -113: the status byte's error-queue bit (4) is set
        stb = dev.ctrl_transfer(class_in, Request.READ_STATUS_BYTE, 0x02, 0, 3)
        assert list(stb) == [Status.SUCCESS, 2, 0]  # with an Interrupt-IN endpoint the byte comes there:
        notify = dev.read(0x83, 2, 1000)
        assert notify[0] == 0x82 and notify[1] & 0x04  # bNotify1 = 0x80 | bTag, bNotify2 = STB (error queue)
        with pytest.raises(usb.core.USBTimeoutError):
            dev.read(0x83, 2, 50)  # one notification per request
        gen.write("FREQ?")  # a reply is waiting unread ...
        assert dev.ctrl_transfer(class_in, Request.INITIATE_CLEAR, 0, 0, 1)[0] == Status.SUCCESS
        assert list(dev.ctrl_transfer(class_in, Request.CHECK_CLEAR_STATUS, 0, 0, 2)) == [Status.SUCCESS, 0]
        assert gen.query("*IDN?").startswith("Agilent")  # ... and gone: no -410, no stale FREQ? reply
        assert emulator.error_queue() == [(-113, "Undefined header")]
    finally:
        gen.close()
        manager.close()


def test_a_timed_out_read_is_aborted_and_the_link_keeps_working(usb_unit):
    _, device = usb_unit
    manager, gen = open_plain(device.resource, timeout_ms=300)
    try:
        device.function.faults.delay_s = 2.0
        started = time.perf_counter()
        with pytest.raises(pyvisa.VisaIOError) as caught:
            gen.query("FREQ?")
        assert caught.value.error_code == constants.StatusCode.error_timeout
        assert time.perf_counter() - started < 1.5  # INITIATE_ABORT_BULK_IN answered by a short packet at once
        device.function.faults.delay_s = 0.0
        assert gen.query("FREQ?") == "+1.000000000000000E+03"
    finally:
        gen.close()
        manager.close()


def test_labrig_driver_over_usb_notices_a_dropped_transfer_and_an_unplugged_cable(usb_unit):
    emulator, device = usb_unit
    generator = Agilent33220A.open(device.resource, timeout_s=0.5, max_vpp=5.0)
    try:
        assert generator.identity.serial == SERIAL
        generator.prepare_safe(math.inf)
        generator.configure_sine(20e3, 1.0)
        generator.output_on()
        device.function.faults.drop_at_command = 1
        started = time.perf_counter()
        with pytest.raises(ConnectionFailed) as caught:
            generator.set_frequency(30e3)
        assert time.perf_counter() - started < 3
        message = one_line(caught.value)
        assert "'FREQ 30000'" in message and "may or may not have taken effect" in message and "Pipe error" in message
        assert generator.frequency() == 30e3  # executed before the transfer failed; re-read on the new link
        device.function.faults.refuse = True  # the cable is pulled
        started = time.perf_counter()
        with pytest.raises(ConnectionFailed) as caught:
            generator.frequency()
        assert time.perf_counter() - started < 3
        assert "No device found" in one_line(caught.value) and "cable" in str(caught.value)
        assert generator.safe_off() is False
        assert emulator.snapshot().output_on  # nothing could reach it
        device.function.faults.refuse = False
        assert generator.safe_off() is True
        assert not emulator.snapshot().output_on
    finally:
        generator.close()


def test_labrig_safe_over_usb(usb_unit, tmp_path, capsys):
    from bench_files import loopback_bench

    from labrig.cli.main import run

    emulator, device = usb_unit
    emulator.handle("OUTP:LOAD INF;:VOLT 1;:OUTP ON")
    bench = loopback_bench(tmp_path / "bench.toml", device.resource, tmp_path, timeout_s=1.0)
    assert run(["safe", "--bench", str(bench)]) == 0
    assert not emulator.snapshot().output_on
    assert "OFF (confirmed)" in capsys.readouterr().out
    device.function.faults.refuse = True
    assert run(["safe", "--bench", str(bench)]) == 1
    assert "front panel" in capsys.readouterr().err.lower()


@pytest.mark.slow
def test_a_short_sim_sweep_over_usb_ends_with_the_output_off(tmp_path):
    rig, speeds = sim_sweep_over("usb", tmp_path)
    assert rig.world is not None and rig.world.server.resource.startswith("USB0::0x0957::0x0407::")
    assert len(speeds) == 2 and speeds["speed_mm_s"].notna().all()
    emulator = rig.world.emulator
    assert not emulator.snapshot().output_on
    assert [on for _, on in emulator.output_log][-1] is False


def test_an_overlong_usb_message_is_discarded_with_too_much_data(usb_unit):
    """Everything read from a device link is hostile: a message over 1 MiB (no EOM yet) is dropped up to
    its EOM with -223, as on the socket, and the link keeps working."""
    from labrig.drivers.sim.scpi_server import MAX_LINE_BYTES

    emulator, device = usb_unit
    dev = usb.core.find(idVendor=AGILENT_VID, idProduct=PRODUCT_33220A)
    chunk = b"x" * (MAX_LINE_BYTES // 2 + 4)
    for btag, eom in ((1, 0), (2, 0), (3, 0), (4, 1)):
        payload = chunk if not eom else b"tail\n"
        dev.write(0x02, HEADER.pack(MsgID.DEV_DEP_MSG_OUT, btag, ~btag & 0xFF, len(payload), eom) + payload
                  + b"\0" * ((4 - len(payload)) % 4), 5000)
    assert emulator.error_queue() == [(-223, "Too much data")]
    message = b"*IDN?\n"
    dev.write(0x02, HEADER.pack(MsgID.DEV_DEP_MSG_OUT, 5, ~5 & 0xFF, len(message), 1) + message + b"\0\0")
    dev.write(0x02, HEADER.pack(MsgID.REQUEST_DEV_DEP_MSG_IN, 6, ~6 & 0xFF, 1024, 0))
    reply = bytes(dev.read(0x86, 1024, 1000))
    assert reply[12:].startswith(b"Agilent Technologies,33220A")
