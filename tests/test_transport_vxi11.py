"""VXI-11 end to end: the emulator behind labrig's VXI-11 server (ONC RPC portmapper, core and abort
channels), reached through pyvisa-py's own VXI-11 client as `TCPIP0::127.0.0.1::inst0::INSTR` (portmapper
on port 111, in a private network namespace so no xdist worker or system rpcbind clashes) and as the
portmapper-free `TCPIP0::127.0.0.1,<port>::inst0::INSTR`; then labrig's driver, sim world and `labrig safe`,
including the real multi-client rule of a VXI-11 instrument: any link may send, only a device lock excludes."""

from __future__ import annotations

import math
import time

import pytest
import pyvisa
from transport_helpers import in_private_network, sim_sweep_over

from labrig.drivers.agilent33220a import Agilent33220A
from labrig.drivers.errors import ConnectionFailed, DriverError, InstrumentTimeout
from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.vxi11_server import VXI11Server

pytestmark = pytest.mark.filterwarnings("ignore:.*hislip resource discovery:UserWarning")


@pytest.fixture
def vxi11_unit():
    emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    with VXI11Server(emulator, portmap_port=None) as server:
        yield emulator, server


def open_plain(resource: str, timeout_ms: int = 1000):
    manager = pyvisa.ResourceManager("@py")
    return manager, manager.open_resource(resource, read_termination="\n", write_termination="\n",
                                          timeout=timeout_ms)


def one_line(error: DriverError) -> str:
    message = str(error)
    assert "\n" not in message and " — " in message and len(message) < 400
    return message


def test_the_portmapper_on_port_111_and_the_core_channel_through_pyvisa_py():
    def body() -> list[str]:
        emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
        with VXI11Server(emulator, portmap_port=111) as server:
            assert server.resource == "TCPIP0::127.0.0.1::inst0::INSTR"
            manager, gen = open_plain(server.resource)
            try:
                replies = [gen.query("*IDN?"), gen.query("FREQ 2E4;:FREQ?")]
                gen.write("NO:SUCH:HEADER")
                replies.append(str(gen.read_stb() & 0x04))  # device_readstb: the error-queue bit
                gen.write("FREQ?")
                gen.clear()  # device_clear: the unread reply is dropped
                replies.append(gen.query("SYST:ERR?"))
                assert server.links == 1
            finally:
                gen.close()
                manager.close()
            deadline = time.monotonic() + 2
            while server.links and time.monotonic() < deadline:
                time.sleep(0.01)
            replies.append(str(server.links))  # destroy_link on close
            return replies

    idn, freq, error_bit, error, links = in_private_network(body)
    assert idn.startswith("Agilent Technologies,33220A,")
    assert freq == "+2.000000000000000E+04" and error_bit == "4"
    assert error == '-113,"Undefined header"' and links == "0"


def test_reads_are_split_by_request_size_and_end_with_the_end_reason(vxi11_unit):
    emulator, server = vxi11_unit
    manager, gen = open_plain(server.resource)
    try:
        gen.write("DATA VOLATILE," + ",".join(f"{math.cos(i / 7):.4f}" for i in range(2000)))
        assert gen.query("DATA:ATTR:POIN? VOLATILE") == "+2000"
        gen.write("*IDN?")
        assert gen.read_bytes(8) == b"Agilent "  # REQCNT: the rest stays for the next device_read
        assert gen.read().startswith("Technologies,33220A")
    finally:
        gen.close()
        manager.close()


def test_labrig_driver_over_vxi11_notices_faults_within_seconds(vxi11_unit):
    emulator, server = vxi11_unit
    generator = Agilent33220A.open(server.resource, timeout_s=0.5, max_vpp=5.0)
    try:
        generator.prepare_safe(math.inf)
        generator.configure_sine(20e3, 1.0)
        generator.output_on()
        server.faults.delay_s = 2.0  # every reply late
        started = time.perf_counter()
        with pytest.raises(InstrumentTimeout) as caught:
            generator.frequency()
        assert time.perf_counter() - started < 6
        assert "'FREQ?'" in one_line(caught.value)
        server.faults.delay_s = 0.0
        assert generator.frequency() == 20e3  # the link is re-opened once replies are prompt again
        server.faults.drop_at_command = 1  # executed, then the connection is cut unanswered
        with pytest.raises(DriverError) as dropped:
            generator.set_frequency(30e3)
        assert "may or may not have taken effect" in one_line(dropped.value)
        assert generator.frequency() == 30e3
        server.refuse(True)
        server.drop_connections()
        started = time.perf_counter()
        with pytest.raises(ConnectionFailed) as gone:
            generator.frequency()
        assert time.perf_counter() - started < 6
        one_line(gone.value)
        assert generator.safe_off() is False and emulator.snapshot().output_on
        server.refuse(False)
        assert generator.safe_off() is True and not emulator.snapshot().output_on
    finally:
        generator.close()


class OtherProgram:
    """Another program's VXI-11 link, through pyvisa-py's own VXI-11 client class (not a ResourceManager:
    `labrig safe` run in this process closes pyvisa's shared @py library, which would close it too)."""

    def __init__(self, server: VXI11Server) -> None:
        from pyvisa_py.tcpip import Vxi11CoreClient

        self.client = Vxi11CoreClient(server.host, server.core.port, 2000)
        error, self.link, _, _ = self.client.create_link(1234, 0, 0, "inst0")
        assert error == 0

    def write(self, text: str) -> int:
        error, _ = self.client.device_write(self.link, 1000, 0, 8, text.encode() + b"\n")
        return int(error)

    def query(self, text: str) -> str:
        assert self.write(text) == 0
        error, _, data = self.client.device_read(self.link, 1024, 1000, 0, 0, 0)
        assert error == 0
        return bytes(data).decode().strip()

    def lock(self) -> int:
        return int(self.client.device_lock(self.link, 0, 0))

    def unlock(self) -> int:
        return int(self.client.device_unlock(self.link))

    def close(self) -> None:
        self.client.destroy_link(self.link)
        self.client.close()


def test_labrig_safe_while_another_vxi11_client_drives_the_unit(vxi11_unit, tmp_path, capsys):
    """A real VXI-11 instrument takes commands from every link (no controller rule): `labrig safe` from
    another terminal switches the output off even while a second program holds a link and switched it on."""
    from bench_files import loopback_bench

    from labrig.cli.main import run

    emulator, server = vxi11_unit
    other = OtherProgram(server)
    try:
        other.write("OUTP:LOAD INF;:VOLT 1;:OUTP ON")
        assert other.query("OUTP?") == "1"
        bench = loopback_bench(tmp_path / "bench.toml", server.resource, tmp_path, timeout_s=1.0)
        assert run(["safe", "--bench", str(bench)]) == 0
        assert "OFF (confirmed)" in capsys.readouterr().out
        assert not emulator.snapshot().output_on
        assert other.query("OUTP?") == "0"  # the other program sees it
    finally:
        other.close()


def test_labrig_safe_against_a_device_lock_tells_the_user_to_use_the_front_panel(vxi11_unit, tmp_path, capsys):
    """VXI-11 device_lock is the one thing that keeps other links out: `labrig safe` then cannot reach
    the output and must say so loudly (exit 1, front-panel instruction), never claim OFF."""
    from bench_files import loopback_bench

    from labrig.cli.main import run

    emulator, server = vxi11_unit
    other = OtherProgram(server)
    try:
        other.write("OUTP:LOAD INF;:VOLT 1;:OUTP ON")
        assert other.lock() == 0
        bench = loopback_bench(tmp_path / "bench.toml", server.resource, tmp_path, timeout_s=0.5)
        started = time.perf_counter()
        assert run(["safe", "--bench", str(bench)]) == 1
        assert time.perf_counter() - started < 10
        assert "front panel" in capsys.readouterr().err.lower()
        assert emulator.snapshot().output_on
        assert other.unlock() == 0
        assert run(["safe", "--bench", str(bench)]) == 0
        assert not emulator.snapshot().output_on
    finally:
        other.close()


@pytest.mark.slow
def test_a_short_sim_sweep_over_vxi11_ends_with_the_output_off(tmp_path):
    rig, speeds = sim_sweep_over("vxi11", tmp_path)
    assert rig.world is not None and "::inst0::INSTR" in rig.world.server.resource
    assert len(speeds) == 2 and speeds["speed_mm_s"].notna().all()
    assert not rig.world.emulator.snapshot().output_on


def test_hostile_rpc_input_closes_only_that_connection(vxi11_unit):
    """Everything read from a socket is hostile: a record claiming 2 GiB, a non-CALL message, an unknown
    program and a device_write that never ends are refused without taking the server down."""
    import socket
    import struct

    from labrig.drivers.sim.scpi_server import MAX_LINE_BYTES
    from labrig.drivers.sim.vxi11_server import CORE_PROG

    emulator, server = vxi11_unit
    with socket.create_connection(("127.0.0.1", server.core.port), timeout=5) as sock:
        sock.sendall(struct.pack(">I", 0x80000000 | 0x7FFFFFFF))  # a 2 GiB record: the connection is closed
        assert sock.recv(16) == b""
    with socket.create_connection(("127.0.0.1", server.core.port), timeout=5) as sock:
        call = struct.pack(">IIIIII", 7, 0, 2, CORE_PROG + 1, 1, 0) + struct.pack(">IIII", 0, 0, 0, 0)
        sock.sendall(struct.pack(">I", 0x80000000 | len(call)) + call)
        reply = sock.recv(64)
        assert struct.unpack(">IIIIII", reply[4:28])[5] == 1  # PROG_UNAVAIL
    other = OtherProgram(server)
    try:
        chunk = b"x" * 65536
        for _ in range(MAX_LINE_BYTES // len(chunk) + 2):  # never an END: over the cap, then discarded
            assert other.client.device_write(other.link, 1000, 0, 0, chunk)[0] == 0
        other.client.device_write(other.link, 1000, 0, 8, b"tail of the long message\n")
        assert other.query("SYST:ERR?") == '-223,"Too much data"'
        assert other.query("*IDN?").startswith("Agilent")  # the link still works
    finally:
        other.close()
