"""Wire faults through real pyvisa + pyvisa-py: each gives a clear DriverError and the output ends up OFF."""

from __future__ import annotations

import math
import time

import pytest

from labrig.drivers.agilent33220a import Agilent33220A
from labrig.drivers.errors import BadReply, ConnectionFailed, DriverError, InstrumentTimeout
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import Faults, SCPIServer

TIMEOUT_S = 0.3


def switch_on(generator: Agilent33220A) -> None:
    generator.prepare_safe(math.inf)
    generator.configure_sine(20e3, 1.0)
    generator.output_on()


def assert_one_line(error: DriverError) -> str:
    message = str(error)
    assert "\n" not in message and " — " in message and len(message) < 400
    return message


def test_delayed_replies_time_out_with_a_fix_and_safe_off_still_switches_off(generator, server, emulator):
    switch_on(generator)
    server.faults.delay_s = 1.0  # well past the 0.3 s client timeout
    started = time.perf_counter()
    with pytest.raises(InstrumentTimeout) as caught:
        generator.frequency()
    assert time.perf_counter() - started < 10  # bounded: one retry, no endless waiting
    message = assert_one_line(caught.value)
    assert "'FREQ?'" in message and "raise the timeout" in message
    assert emulator.snapshot().output_on  # a query does not change anything
    assert generator.safe_off() is False  # sent, but the reply never came back in time
    assert emulator.snapshot().output_on is False
    server.faults.delay_s = 0.0
    assert generator.output_is_on() is False  # the link recovers once replies are prompt again


def test_a_drop_during_a_setting_raises_without_resending(generator, server, emulator):
    switch_on(generator)
    server.faults.drop_at_command = 1  # the FREQ message itself: executed, then the link is cut
    with pytest.raises(InstrumentTimeout) as caught:
        generator.set_frequency(30e3)
    message = assert_one_line(caught.value)
    assert "'FREQ 30000' to" in message and "may or may not have taken effect" in message
    assert "nothing was re-sent" in message
    assert emulator.snapshot().frequency_hz == 30e3  # executed, as a real unit would have
    assert generator.frequency() == 30e3  # the caller re-reads on the re-opened link
    assert generator.safe_off() is True
    assert emulator.snapshot().output_on is False


def test_a_drop_during_a_query_is_recovered_transparently(generator, server):
    generator.prepare_safe(math.inf)
    accepted = server.connections_accepted
    server.faults.drop_at_command = 1
    assert generator.frequency() == 1e3
    assert server.connections_accepted == accepted + 1


def test_a_drop_at_outp_off_is_confirmed_after_reconnect(generator, server, emulator):
    switch_on(generator)
    server.faults.drop_at_command = 1  # OUTP OFF executes, then the link is cut
    assert generator.safe_off() is True
    assert emulator.snapshot().output_on is False


def test_garbage_replies_are_bad_replies_and_safe_off_still_switches_off(generator, server, emulator):
    switch_on(generator)
    server.faults.garbage = True
    with pytest.raises(BadReply) as caught:
        generator.amplitude()
    message = assert_one_line(caught.value)
    assert "'VOLT?'" in message and "not a number" in message
    assert generator.safe_off() is False  # cannot confirm through the junk
    assert emulator.snapshot().output_on is False


def test_a_refused_connection_at_open_names_the_resource_and_the_fix(server, emulator):
    server.faults.refuse = True
    with pytest.raises(ConnectionFailed) as caught:
        Agilent33220A.open(server.resource, timeout_s=TIMEOUT_S)
    message = assert_one_line(caught.value)
    assert server.resource in message and "refused" in message.lower()
    server.faults.refuse = False
    with Agilent33220A.open(server.resource, timeout_s=TIMEOUT_S) as gen:
        assert gen.output_is_on() is False
    assert emulator.snapshot().output_on is False


def test_an_instrument_that_vanishes_is_switched_off_after_it_comes_back(generator, server, emulator):
    switch_on(generator)
    server.faults.refuse = True
    server.faults.drop_at_command = 1
    with pytest.raises(ConnectionFailed) as caught:
        generator.set_frequency(25e3)
    assert "could not reconnect" in assert_one_line(caught.value)
    assert generator.safe_off() is False  # unreachable: honest about it
    assert emulator.snapshot().output_on  # nothing could reach the unit
    server.faults.refuse = False
    assert generator.safe_off() is True  # reconnects and switches off
    assert emulator.snapshot().output_on is False


def test_faults_can_be_replaced_wholesale(server):
    server.faults = Faults(refuse=True)
    with pytest.raises(ConnectionFailed):
        Agilent33220A.open(server.resource, timeout_s=TIMEOUT_S)
    server.faults = Faults()
    Agilent33220A.open(server.resource, timeout_s=TIMEOUT_S).close()


def test_server_serves_any_line_handler():
    class Echo:
        def handle(self, line: str) -> str | None:
            return "*IDN?" if line == "*IDN?" else None

    with SCPIServer(Echo()) as srv:
        assert srv.resource == f"TCPIP0::127.0.0.1::{srv.port}::SOCKET"
        with pytest.raises(DriverError, match="not a manufacturer,model,serial,firmware"):
            Agilent33220A.open(srv.resource, timeout_s=TIMEOUT_S)


def test_labrig_safe_from_another_terminal_switches_off_while_a_client_holds_the_generator(tmp_path, capsys):
    import socket

    from bench_files import loopback_bench

    from labrig.cli.main import run

    emulator = Emulator33220A()
    with SCPIServer(emulator) as server:
        holder = socket.create_connection((server.host, server.port), timeout=20)
        holder.sendall(b"OUTP ON;:OUTP?\n")
        assert holder.recv(16).strip() == b"1"  # this client now controls the generator
        try:
            bench = loopback_bench(tmp_path / "bench.toml", server.resource, tmp_path)
            assert run(["safe", "--bench", str(bench)]) == 0
            assert not emulator.snapshot().output_on  # OUTP OFF is obeyed from a read-only client
        finally:
            holder.close()
    assert "OFF (confirmed)" in capsys.readouterr().out
