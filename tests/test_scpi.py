"""The SCPI layer: typed replies, error-queue draining, the reconnect policy and error translation."""

from __future__ import annotations

import logging
import socket

import pytest
from pyvisa import constants
from pyvisa.errors import VisaIOError

from labrig.drivers.errors import (
    BadReply,
    ConnectionFailed,
    InstrumentError,
    InstrumentTimeout,
    SCPIError,
    WrongInstrument,
)
from labrig.drivers.scpi import MAX_ERROR_READS, RetryPolicy, SCPIConnection, parse_error_entry

IDN = "Agilent Technologies,33220A,MY44012345,2.02-2.02-22-2"
NO_ERROR = '+0,"No error"'
FAST = RetryPolicy(reconnects=1, query_retries=1, backoff_s=0.0)


def timeout() -> VisaIOError:
    return VisaIOError(constants.StatusCode.error_timeout)


def connect(resources: list, name: str = "fake", retry: RetryPolicy = FAST) -> SCPIConnection:
    """A connection whose opener hands out `resources` one per (re)connect."""
    queue = list(resources)
    connection = SCPIConnection(lambda: queue.pop(0), name, timeout_s=0.5, retry=retry)
    connection.connect()
    return connection


# ----- typed replies -----------------------------------------------------------------------------

@pytest.mark.parametrize("reply, value", [
    ("+1.000000000000000E+04", 1e4), ("9.9E+37", 9.9e37), ("-2.5", -2.5), ("+0", 0.0), (".5", 0.5),
])
def test_query_float_parses_nr1_nr2_nr3(fake_resource, reply, value):
    resource = fake_resource([("*IDN?", IDN), ("FREQ?", reply)])
    assert connect([resource]).query_float("FREQ?") == value
    resource.assert_done()


@pytest.mark.parametrize("reply", ["", "nan", "inf", "1_000", "ten", "+1.0E+04;+2", "\xde\xad\xbe\xef"])
def test_garbage_to_a_numeric_query_names_the_command_and_the_reply(fake_resource, reply):
    resource = fake_resource([("*IDN?", IDN), ("FREQ?", reply)])
    with pytest.raises(BadReply) as caught:
        connect([resource]).query_float("FREQ?")
    message = str(caught.value)
    assert "'FREQ?'" in message and repr(reply) in message and "not a number" in message
    assert "\n" not in message


def test_query_int_and_bool(fake_resource):
    resource = fake_resource([("*IDN?", IDN), ("*OPC?", "+1"), ("OUTP?", "0"), ("OUTP?", "ON"),
                              ("OUTP?", "2")])
    connection = connect([resource])
    assert connection.query_int("*OPC?") == 1
    assert connection.query_bool("OUTP?") is False
    assert connection.query_bool("OUTP?") is True
    with pytest.raises(BadReply, match="not 0 or 1"):
        connection.query_bool("OUTP?")


def test_parse_error_entry_keeps_commas_in_the_message():
    assert parse_error_entry('-113,"Undefined header; keyword, bad"') == (-113, "Undefined header; keyword, bad")
    assert parse_error_entry('+0,"No error"') == (0, "No error")
    with pytest.raises(BadReply):
        parse_error_entry("junk")


# ----- error queue -------------------------------------------------------------------------------

def test_a_setting_drains_the_whole_error_queue(fake_resource):
    resource = fake_resource([
        ("*IDN?", IDN), ("FOO 1", None),
        ("SYST:ERR?", '-113,"Undefined header"'), ("SYST:ERR?", '-222,"Data out of range"'),
        ("SYST:ERR?", NO_ERROR),
    ])
    with pytest.raises(SCPIError) as caught:
        connect([resource]).write("FOO 1")
    assert caught.value.errors == [(-113, "Undefined header"), (-222, "Data out of range")]
    assert "-113" in str(caught.value) and "-222" in str(caught.value)
    resource.assert_done()


def test_an_error_queue_that_never_empties_is_read_a_bounded_number_of_times(fake_resource):
    pairs = [("*IDN?", IDN), ("X", None)] + [("SYST:ERR?", '-350,"Queue overflow"')] * MAX_ERROR_READS
    resource = fake_resource(pairs)
    with pytest.raises(SCPIError) as caught:
        connect([resource]).write("X")
    assert len(caught.value.errors) == MAX_ERROR_READS
    resource.assert_done()


def test_unchecked_write_sends_only_the_command(fake_resource):
    resource = fake_resource([("*IDN?", IDN), ("OUTP OFF", None)])
    connect([resource]).write("OUTP OFF", check=False)
    resource.assert_done()


def test_every_exchange_is_logged_at_debug(fake_resource, caplog):
    resource = fake_resource([("*IDN?", IDN), ("FREQ?", "+1.0E+03")])
    with caplog.at_level(logging.DEBUG, logger="labrig.drivers.scpi"):
        connect([resource], name="gen").query("FREQ?")
    lines = [record.getMessage() for record in caplog.records if record.name == "labrig.drivers.scpi"]
    assert lines == ["gen >> *IDN?", f"gen << {IDN}", "gen >> FREQ?", "gen << +1.0E+03"]


# ----- reconnect policy --------------------------------------------------------------------------

def test_a_query_is_retried_on_a_fresh_link_after_a_timeout(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ?", timeout()), ("SYST:ERR?", timeout())])
    second = fake_resource([("*IDN?", IDN), ("SYST:ERR?", NO_ERROR), ("FREQ?", "+2.0E+03")])
    connection = connect([first, second])
    assert connection.query_float("FREQ?") == 2e3
    assert first.closed
    first.assert_done(), second.assert_done()


def test_a_refused_query_is_an_instrument_error_not_a_timeout(fake_resource):
    resource = fake_resource([("*IDN?", IDN), ("FOO?", timeout()),
                              ("SYST:ERR?", '-113,"Undefined header"'), ("SYST:ERR?", NO_ERROR)])
    connection = connect([resource])
    with pytest.raises(InstrumentError) as caught:
        connection.query("FOO?")
    assert str(caught.value).startswith("33220A refused 'FOO?': -113 Undefined header — ")
    assert caught.value.code == -113 and isinstance(caught.value, SCPIError)
    assert connection.connected and not resource.closed  # the link is fine: no reconnect
    resource.assert_done()


def test_a_refused_query_against_the_emulator_is_reported_at_once(server):
    connection = SCPIConnection.open(server.resource, timeout_s=0.3)
    try:
        accepted = server.connections_accepted
        with pytest.raises(InstrumentError, match=r"33220A refused 'FUNC:BOGUS\?': -113 Undefined header"):
            connection.query("FUNC:BOGUS?")
        assert server.connections_accepted == accepted  # told apart from a dead link without reconnecting
        assert connection.query_float("FREQ?") == 1e3
    finally:
        connection.close()


@pytest.mark.parametrize("resource, extra", [("USB0::0x0957::0x0407::MY44012345::INSTR", "usb"),
                                             ("GPIB0::10::INSTR", "gpib")])
def test_a_missing_transport_package_names_the_extra(resource, extra, monkeypatch):
    import pyvisa.highlevel

    def refuse(*args, **kwargs):
        raise ValueError("Please install PyUSB to use this resource type.\nNo module named 'usb'"
                         if extra == "usb"
                         else "Please install linux-gpib (Linux) or gpib-ctypes.\nNo module named 'gpib'")

    monkeypatch.setattr(pyvisa.highlevel.ResourceManager, "open_resource", refuse)
    with pytest.raises(ConnectionFailed) as caught:
        SCPIConnection.open(resource, timeout_s=0.3)
    message = str(caught.value)
    assert f"pip install -e '.[{extra}]'" in message and resource in message and "\n" not in message


def test_a_failed_setting_is_never_resent(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ 1000", None), ("SYST:ERR?", timeout())])
    second = fake_resource([("*IDN?", IDN), ("SYST:ERR?", NO_ERROR)])
    connection = connect([first, second])
    with pytest.raises(InstrumentTimeout) as caught:
        connection.write("FREQ 1000")
    message = str(caught.value)
    assert "may or may not have taken effect" in message and "re-read the instrument state" in message
    assert (first.written + second.written).count("FREQ 1000") == 1
    first.assert_done(), second.assert_done()
    assert connection.connected  # re-opened, ready for the caller's read-back


def test_a_dropped_write_becomes_connection_failed_after_reconnecting(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("OUTP ON", fake_resource.write_fails(ConnectionResetError(104, "reset")))])
    second = fake_resource([("*IDN?", IDN), ("SYST:ERR?", NO_ERROR)])
    with pytest.raises(ConnectionFailed, match="'OUTP ON' to fake may or may not"):
        connect([first, second]).write("OUTP ON")


def test_queries_give_up_after_the_retry_budget(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ?", timeout()), ("SYST:ERR?", timeout())])
    second = fake_resource([("*IDN?", IDN), ("SYST:ERR?", NO_ERROR), ("FREQ?", timeout()), ("SYST:ERR?", timeout())])
    third = fake_resource([("*IDN?", IDN), ("SYST:ERR?", NO_ERROR)])
    with pytest.raises(InstrumentTimeout) as caught:
        connect([first, second, third]).query("FREQ?")
    assert "no reply to 'FREQ?' from fake within 0.5 s" in str(caught.value)
    assert "raise the timeout" in str(caught.value)


def test_a_link_that_cannot_be_reopened_raises_connection_failed(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ?", timeout()), ("SYST:ERR?", timeout())])
    dead = fake_resource([("*IDN?", fake_resource.write_fails(ConnectionRefusedError(111, "Connection refused")))])
    with pytest.raises(ConnectionFailed, match="could not reconnect"):
        connect([first, dead]).query("FREQ?")


def test_a_different_instrument_after_reconnect_is_refused(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ?", timeout()), ("SYST:ERR?", timeout())])
    other = fake_resource([("*IDN?", "Agilent Technologies,33220A,MY99999999,2.02-2.02-22-2")])
    with pytest.raises(WrongInstrument, match="after reconnecting"):
        connect([first, other]).query("FREQ?")


def test_an_interrupted_query_drops_the_link_so_no_late_reply_is_misread(fake_resource):
    first = fake_resource([("*IDN?", IDN), ("FREQ?", KeyboardInterrupt())])
    second = fake_resource([("*IDN?", IDN), ("OUTP?", "0")])
    connection = connect([first, second])
    with pytest.raises(KeyboardInterrupt):
        connection.query("FREQ?")
    assert not connection.connected and first.closed
    assert connection.query_bool("OUTP?") is False  # asked on a fresh link
    second.assert_done()


def test_retry_policy_is_bounded():
    with pytest.raises(ValueError):
        RetryPolicy(reconnects=50)


# ----- opening through real pyvisa ---------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_a_refused_port_is_a_one_line_connection_failed():
    resource = f"TCPIP0::127.0.0.1::{_free_port()}::SOCKET"
    with pytest.raises(ConnectionFailed) as caught:
        SCPIConnection.open(resource, timeout_s=0.3)
    message = str(caught.value)
    assert resource in message and "refused" in message.lower() and "port" in message
    assert "\n" not in message


def test_an_invalid_resource_string_names_the_fix():
    with pytest.raises(ConnectionFailed, match="not a valid VISA resource string.*TCPIP0::"):
        SCPIConnection.open("not-a-resource", timeout_s=0.3)


def test_an_unknown_visa_backend_names_the_fix():
    with pytest.raises(ConnectionFailed, match="backend '@nosuch' is not available"):
        SCPIConnection.open("TCPIP0::127.0.0.1::5025::SOCKET", timeout_s=0.3, backend="@nosuch")


def test_open_against_the_emulator_probes_identity(server):
    connection = SCPIConnection.open(server.resource, timeout_s=0.3)
    try:
        assert connection.idn.startswith("Agilent Technologies,33220A,")
        assert connection.query_float("FREQ?") == 1e3
    finally:
        connection.close()
    connection.close()  # twice is harmless
