"""SCPI over pyvisa: typed queries, error-queue checks after settings, and a reconnect policy that is safe.

Settings are never re-sent after a link failure (the instrument may already have executed them): the link
is re-opened and the caller gets an error telling it to re-read the state.  Queries may be retried after a
reconnect.  Every exchange is logged at DEBUG on the `labrig.drivers.scpi` logger (`>>` sent, `<<` received).
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Literal, Protocol

import pyvisa
from pydantic import BaseModel, ConfigDict, Field
from pyvisa import constants, rname
from pyvisa import errors as visa_errors

from labrig.drivers.errors import (
    BadReply,
    ConnectionFailed,
    DriverError,
    InstrumentError,
    InstrumentTimeout,
    LinkError,
    SCPIError,
    WrongInstrument,
)
from labrig.drivers.visa_resource import EXAMPLES, resource_problem, serial_device_problem

log = logging.getLogger("labrig.drivers.scpi")
#: A reply slower than this is warned about (a healthy 33220A on LAN or USB answers in a few milliseconds).
SLOW_REPLY_S = 0.5
SLOW_REPLY_WARN_EVERY_S = 60.0

ERROR_QUERY = "SYST:ERR?"
#: Reads of SYST:ERR? before giving up on an error queue that never empties (the queue holds 20).
MAX_ERROR_READS = 25

_NR1 = re.compile(r"[+-]?[0-9]+")
_NRF = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_ERROR_ENTRY = re.compile(r'([+-]?[0-9]+)\s*,\s*"(.*)"', re.DOTALL)
_TRUE = {"1", "ON"}
_FALSE = {"0", "OFF"}


class MessageResource(Protocol):
    """The part of a pyvisa message-based resource this layer uses (a test fake can provide it)."""

    def write(self, message: str) -> object: ...

    def read(self) -> str: ...

    def close(self) -> None: ...


class RetryPolicy(BaseModel):
    """How hard to try after a timeout or a dropped link; bounded so a dead instrument fails fast."""

    model_config = ConfigDict(frozen=True)

    reconnects: int = Field(1, ge=0, le=5, description="re-open attempts after the link failed")
    query_retries: int = Field(1, ge=0, le=5, description="re-sends of a query after a reconnect")
    backoff_s: float = Field(0.05, ge=0.0, le=5.0, description="pause before each re-open attempt")


class _LinkFailure(Exception):
    """Internal: one exchange failed on the wire (kind says how)."""

    def __init__(self, kind: Literal["timeout", "refused", "dropped"], detail: str) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


class VisaOpener:
    """Opens one VISA resource with LF terminations and a timeout; owns its ResourceManager."""

    def __init__(self, resource: str, timeout_s: float, backend: str = "@py") -> None:
        self.resource = resource
        self.timeout_s = timeout_s
        self.backend = backend
        self._manager: pyvisa.ResourceManager | None = None

    def __call__(self) -> MessageResource:
        problem = resource_problem(self.resource) or serial_device_problem(self.resource)
        if problem is not None:  # checked again here: whatever the caller, no URL handler or path reaches pyvisa
            raise ConnectionFailed(f"{self.resource!r} is not a valid VISA resource string for labrig: it {problem}",
                                   f"use e.g. {EXAMPLES}")
        try:
            rname.parse_resource_name(self.resource)
        except ValueError:
            raise ConnectionFailed(
                f"{self.resource!r} is not a valid VISA resource string",
                "use e.g. TCPIP0::192.168.1.5::5025::SOCKET or USB0::0x0957::0x0407::<serial>::INSTR",
            ) from None
        if self._manager is None:
            try:
                self._manager = pyvisa.ResourceManager(self.backend)
            except (ValueError, OSError, visa_errors.Error) as exc:
                raise ConnectionFailed(
                    f"VISA backend {self.backend!r} is not available ({_one_line(exc)})",
                    "use the default '@py' (pyvisa-py) or install the vendor VISA library",
                ) from None
        try:
            resource = self._manager.open_resource(
                self.resource,
                read_termination="\n",
                write_termination="\n",
                timeout=max(1, round(self.timeout_s * 1000)),
                encoding="latin-1",  # junk bytes then show up in the error instead of a UnicodeDecodeError
            )
            if not isinstance(resource, pyvisa.resources.MessageBasedResource):
                resource.close()
                raise ConnectionFailed(f"{self.resource} is not a message-based instrument",
                                       "give the generator's INSTR or SOCKET resource")
        except visa_errors.VisaIOError as exc:
            raise _LinkFailure("refused", _one_line(exc)) from None
        except ValueError as exc:
            _raise_if_missing_transport(self.resource, exc)
            raise _LinkFailure("refused", _one_line(exc)) from None
        except (OSError, TypeError) as exc:  # TypeError: pyserial's answer to some port settings
            raise _LinkFailure("refused", _one_line(exc)) from None
        if self.resource.upper().endswith("::SOCKET"):
            _disable_nagle(resource)
        return resource

    def close(self) -> None:
        """Close the ResourceManager (and with it any resource it still holds)."""
        manager, self._manager = self._manager, None
        if manager is not None:
            try:
                manager.close()
            except Exception as exc:  # closing must never raise
                log.debug("closing the VISA resource manager failed: %s", exc)


class SCPIConnection:
    """One SCPI instrument link: typed queries, error-checked settings, safe reconnects, protocol log."""

    def __init__(
        self,
        opener: Callable[[], MessageResource],
        name: str,
        *,
        timeout_s: float | None = None,
        retry: RetryPolicy | None = None,
    ) -> None:
        self.name = name
        self.timeout_s = timeout_s
        self.retry = retry or RetryPolicy()
        self.idn: str | None = None
        self._opener = opener
        self._resource: MessageResource | None = None
        self._lock = threading.RLock()
        #: How many times the link was opened; a change during a step means it was lost and re-opened.
        self.opens = 0
        self._slow_warned_at: float | None = None
        #: Seconds from sending each query to its reply (the last 200), for "replies are slow" warnings.
        self.reply_times_s: deque[float] = deque(maxlen=200)

    @classmethod
    def open(
        cls,
        resource: str,
        timeout_s: float = 2.0,
        *,
        backend: str = "@py",
        retry: RetryPolicy | None = None,
    ) -> SCPIConnection:
        """Open a VISA resource (LF terminations, `timeout_s`) and probe it with `*IDN?`."""
        if not timeout_s > 0:
            raise DriverError(f"timeout_s must be positive, got {timeout_s}", "give a timeout such as 2.0 seconds")
        connection = cls(VisaOpener(resource, timeout_s, backend), resource, timeout_s=timeout_s, retry=retry)
        connection.connect()
        return connection

    # ----- link management -----------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """True while a resource is open (it may still turn out to be dead at the next exchange)."""
        return self._resource is not None

    def connect(self) -> str:
        """Open the resource and probe it with `*IDN?`; returns and stores the identity string."""
        with self._lock:
            self._close_resource()
            try:
                self._resource = self._opener()
                self.opens += 1
                idn = self._exchange("*IDN?", expect_reply=True)
            except _LinkFailure as failure:
                self._close_resource()
                raise self._connect_error(failure) from None
            if not (idn.isascii() and idn.isprintable() and idn.strip()):
                self._close_resource()
                raise self._bad_reply("*IDN?", idn, "an identity string")
            if self.idn is not None and idn != self.idn:
                self._close_resource()
                raise WrongInstrument(
                    f"after reconnecting, {self.name} identifies as {idn!r} instead of {self.idn!r}",
                    "check which instrument is at this address before continuing",
                )
            self.idn = idn
            return idn

    def close(self) -> None:
        """Close the link without sending anything; safe to call twice."""
        with self._lock:
            self._close_resource()
            closer = getattr(self._opener, "close", None)
            if callable(closer):
                closer()

    def _close_resource(self) -> None:
        resource, self._resource = self._resource, None
        if resource is not None:
            try:
                resource.close()
            except Exception as exc:  # a dead link may fail to close; nothing to do about it
                log.debug("%s: closing the resource failed: %s", self.name, exc)

    def _ensure_connected(self) -> None:
        """Open (and probe) the link if an earlier failure left it closed."""
        if self._resource is None:
            self.connect()

    def _recover(self, during: str) -> bool:
        """Re-open the link after a failure, within the retry policy; raise ConnectionFailed if it stays down.

        Returns False only when reconnects are disabled (the next call then opens the link afresh).
        """
        self._close_resource()
        last: LinkError | BadReply | None = None
        for attempt in range(1, self.retry.reconnects + 1):
            time.sleep(self.retry.backoff_s)
            try:
                self.connect()
            except (LinkError, BadReply) as exc:
                last = exc
                log.warning("%s: reconnect %d/%d failed: %s", self.name, attempt, self.retry.reconnects, exc)
                continue
            log.warning("%s: reconnected after a failure during %r", self.name, during)
            self._discard_stale_errors()
            return True
        if last is None:
            return False
        if isinstance(last, InstrumentTimeout):
            raise InstrumentTimeout(
                f"{self.name} stopped answering during {during!r}, also after reconnecting ({last.problem})",
                "check that the instrument is on and not stuck (power-cycle it if needed); raise the timeout "
                "if the link is slow",
            )
        raise ConnectionFailed(
            f"lost the connection to {self.name} during {during!r} and could not reconnect ({last.problem})",
            "check that the instrument is on and its cable or network is up, then start again",
        )

    def _discard_stale_errors(self) -> None:
        try:
            stale = self._read_error_queue()
        except (LinkError, BadReply, _LinkFailure) as exc:
            log.warning("%s: could not read the error queue after reconnecting: %s", self.name, exc)
            return
        if stale:
            log.warning("%s: error queue after reconnecting held %s", self.name, stale)

    # ----- exchanges -----------------------------------------------------------------------------

    def _exchange(self, command: str, expect_reply: bool) -> str:
        """Send one message (and read one reply); wire failures become `_LinkFailure`."""
        resource = self._resource
        if resource is None:
            raise _LinkFailure("dropped", "the link is closed")
        try:
            log.debug("%s >> %s", self.name, command)
            sent = time.perf_counter()
            resource.write(command)
            if not expect_reply:
                return ""
            reply = resource.read()
            self.reply_times_s.append(time.perf_counter() - sent)
            self._note_latency(command, self.reply_times_s[-1])
        except visa_errors.VisaIOError as exc:
            timed_out = exc.error_code == constants.StatusCode.error_timeout
            raise _LinkFailure("timeout" if timed_out else "dropped", _one_line(exc)) from None
        except ConnectionRefusedError as exc:
            raise _LinkFailure("refused", _one_line(exc)) from None
        except TimeoutError as exc:
            raise _LinkFailure("timeout", _one_line(exc)) from None
        except (OSError, EOFError, visa_errors.Error) as exc:
            raise _LinkFailure("dropped", _one_line(exc)) from None
        except UnicodeDecodeError:
            raise BadReply(
                f"{self.name} answered {command!r} with bytes that are not text",
                "check that the resource is the right instrument and that nothing else talks to it",
            ) from None
        except ValueError as exc:
            # pyvisa-py's USBTMC write turns a failed transfer (a pipe error, an unplugged device) into a
            # bare ValueError: on that link it is a dropped transfer, not a programming error.
            raise _LinkFailure("dropped", _one_line(exc)) from None
        except BaseException:
            # Interrupted mid-exchange (e.g. Ctrl-C): a late reply could be read as the answer to the
            # next query, so drop this link; the next call opens a fresh one.
            self._close_resource()
            raise
        reply = reply.rstrip("\r\n")
        log.debug("%s << %s", self.name, reply)
        return reply

    def _note_latency(self, command: str, seconds: float) -> None:
        """Warn (at most once a minute) when a reply takes longer than `SLOW_REPLY_S`: a late instrument stretches
        every step, and its next delay may be a timeout."""
        if seconds < SLOW_REPLY_S:
            return
        now = time.monotonic()
        if self._slow_warned_at is not None and now - self._slow_warned_at < SLOW_REPLY_WARN_EVERY_S:
            return
        self._slow_warned_at = now
        log.warning("%s took %.2f s to answer %r (it usually answers in milliseconds; timeout %g s): the link or "
                    "the instrument is slow, so the sweep will take longer", self.name, seconds, command[:40],
                    self.timeout_s)

    def write(self, command: str, check: bool = True) -> None:
        """Send a setting and (if `check`) drain SYST:ERR?, raising SCPIError with every queued error.

        A link failure re-opens the link and raises without re-sending: the setting may or may not have
        been executed, so the caller must re-read the state.
        """
        with self._lock:
            self._ensure_connected()
            try:
                self._exchange(command, expect_reply=False)
                queued = self._read_error_queue() if check else []
            except _LinkFailure as failure:
                reopened = self._recover(during=command)
                raise self._setting_error(failure, command, reopened) from None
        if queued:
            raise SCPIError(command, queued, self.name)

    def send_urgent(self, command: str) -> None:
        """Get a safety command (e.g. `OUTP OFF`) onto the wire however the link is: open it without the
        `*IDN?` probe if needed, and on failure re-open and send once more.  Only for idempotent commands;
        nothing is read back and the error queue is left alone."""
        with self._lock:
            last: _LinkFailure | None = None
            for _ in range(2):
                try:
                    if self._resource is None:
                        self._resource = self._opener()
                        self.opens += 1
                    self._exchange(command, expect_reply=False)
                    return
                except _LinkFailure as failure:
                    last = failure
                    self._close_resource()
            assert last is not None
            raise ConnectionFailed(
                f"could not send {command!r} to {self.name} ({last.detail})",
                "check that the instrument is on and reachable; switch its output off at the front panel",
            )

    def query(self, command: str) -> str:
        """Send a query and return its reply; after a timeout or drop, reconnect and ask again (bounded)."""
        with self._lock:
            self._ensure_connected()
            failures = 0
            while True:
                try:
                    return self._exchange(command, expect_reply=True)
                except _LinkFailure as failure:
                    if failure.kind == "timeout":
                        self._raise_if_refused(command)
                    reopened = self._recover(during=command)
                    if not reopened or failures >= self.retry.query_retries:
                        raise self._query_error(failure, command) from None
                    failures += 1
                    log.warning("%s: re-sending query %r after %s", self.name, command, failure.kind)

    def median_reply_s(self) -> float | None:
        """Median time of the recent replies (None before the first)."""
        times = sorted(self.reply_times_s)
        if not times:
            return None
        middle = len(times) // 2
        return times[middle] if len(times) % 2 else (times[middle - 1] + times[middle]) / 2

    def _raise_if_refused(self, command: str) -> None:
        """After a query timed out: if the instrument queued an error for it, raise InstrumentError.

        A unit that refuses a query (e.g. -113) sends no reply, which looks like a dead link; its error
        queue tells the two apart.  Any trouble reading the queue leaves the timeout to the caller.
        """
        try:
            queued = self._read_error_queue()
        except (_LinkFailure, BadReply) as exc:
            log.debug("%s: error queue unreadable after a timeout on %r: %s", self.name, command, exc)
            return
        if queued:
            raise InstrumentError(command, queued, self._who(), self.name)

    def _who(self) -> str:
        """The model from `*IDN?` (e.g. 33220A), else the resource name."""
        fields = (self.idn or "").split(",")
        return fields[1].strip() if len(fields) >= 2 and fields[1].strip() else self.name

    def query_float(self, command: str) -> float:
        """Query an NR1/NR2/NR3 number, e.g. `+1.000000000000000E+04`."""
        return reply_float(self.query(command), command, self)

    def query_many(self, commands: Sequence[str]) -> list[str]:
        """Several queries in one message (`OUTP?;:FREQ?`): one round trip, one reply per query.

        Each query is made absolute (leading `:`) so none is read relative to the one before it.
        """
        message = ";".join(c if c.startswith((":", "*")) or i == 0 else ":" + c for i, c in enumerate(commands))
        replies = self.query(message).split(";")
        if len(replies) != len(commands):
            raise self._bad_reply(message, ";".join(replies), f"{len(commands)} replies separated by ';'")
        return replies

    def query_floats(self, commands: Sequence[str]) -> list[float]:
        """`query_many` of numeric queries."""
        replies = self.query_many(commands)
        return [reply_float(reply, command, self) for reply, command in zip(replies, commands, strict=False)]

    def query_int(self, command: str) -> int:
        """Query an NR1 integer, e.g. `+1`."""
        reply = self.query(command)
        if not _NR1.fullmatch(reply.strip()):
            raise self._bad_reply(command, reply, "an integer")
        return int(reply)

    def query_bool(self, command: str) -> bool:
        """Query a boolean (`0`/`1`, or `OFF`/`ON`)."""
        return reply_bool(self.query(command), command, self)

    def drain_errors(self) -> list[tuple[int, str]]:
        """Read SYST:ERR? until `+0` and return every (code, message) read, oldest first."""
        with self._lock:
            self._ensure_connected()
            try:
                return self._read_error_queue()
            except _LinkFailure as failure:
                self._recover(during=ERROR_QUERY)
                raise self._query_error(failure, ERROR_QUERY) from None

    def check_errors(self, after: str = "the last command") -> None:
        """Raise SCPIError if the instrument's error queue is not empty."""
        queued = self.drain_errors()
        if queued:
            raise SCPIError(after, queued, self.name)

    def _read_error_queue(self) -> list[tuple[int, str]]:
        queued: list[tuple[int, str]] = []
        for _ in range(MAX_ERROR_READS):
            reply = self._exchange(ERROR_QUERY, expect_reply=True)
            code, message = parse_error_entry(reply, self.name)
            if code == 0:
                return queued
            queued.append((code, message))
        log.warning("%s: the error queue did not empty after %d reads", self.name, MAX_ERROR_READS)
        return queued

    # ----- error messages ------------------------------------------------------------------------

    def _timeout_text(self) -> str:
        return f" within {self.timeout_s:g} s" if self.timeout_s else ""

    def _connect_error(self, failure: _LinkFailure) -> LinkError:
        if failure.kind == "timeout":
            return InstrumentTimeout(
                f"no reply to '*IDN?' from {self.name}{self._timeout_text()}",
                "check the resource string, that the instrument is on and connected, and raise the timeout "
                "if the link is slow",
            )
        return ConnectionFailed(f"cannot connect to {self.name} ({failure.detail})", _connect_fix(self.name))

    def _query_error(self, failure: _LinkFailure, command: str) -> LinkError:
        if failure.kind == "timeout":
            return InstrumentTimeout(
                f"no reply to {command!r} from {self.name}{self._timeout_text()}, even after reconnecting",
                "check the cable or network and that the instrument is not busy or in an error state; "
                "raise the timeout if the link is slow",
            )
        return ConnectionFailed(
            f"the link to {self.name} failed during {command!r} ({failure.detail})",
            "check the cable or network and that the instrument is on, then retry",
        )

    def _setting_error(self, failure: _LinkFailure, command: str, reopened: bool) -> LinkError:
        happened = "got no reply" + self._timeout_text() if failure.kind == "timeout" else failure.detail
        problem = f"{command!r} to {self.name} may or may not have taken effect ({happened})"
        link = "the link was re-opened" if reopened else "the link was closed"
        fix = f"{link} and nothing was re-sent; re-read the instrument state before continuing"
        if failure.kind == "timeout":
            return InstrumentTimeout(problem, fix)
        return ConnectionFailed(problem, fix)

    def _bad_reply(self, command: str, reply: str, expected: str) -> BadReply:
        return BadReply(
            f"{self.name} answered {command!r} with {_clip(reply)!r}, which is not {expected}",
            "check that the resource is the right instrument and that nothing else talks to it, then retry",
        )


def _connect_fix(resource: str) -> str:
    """What to check when a link cannot be opened, by transport."""
    kind = resource.upper()
    if kind.startswith("USB"):
        return ("check that the instrument is on and its USB cable plugged in, and that the serial number in the "
                "resource string is the unit's (python -m pyvisa info / list_resources shows it)")
    if kind.startswith("GPIB"):
        return "check that the instrument is on, its GPIB cable seated and its address the one in the resource string"
    if kind.endswith("::INSTR"):
        return ("check that the instrument is on and its IP address right; VXI-11 (inst0) needs the unit's "
                "portmapper on TCP port 111 to be reachable")
    return ("check that the instrument is on and that the address and port are right "
            "(a 33220A's raw SCPI socket is port 5025)")


def _disable_nagle(resource: Any) -> None:
    """Set TCP_NODELAY, as NI-VISA does by default: without it a setting followed by `SYST:ERR?` (two
    writes in a row) waits ~40 ms for the instrument's delayed ACK.  pyvisa-py 0.8.1 rejects the VISA
    attribute, so fall back to its session's socket."""
    try:
        resource.set_visa_attribute(constants.ResourceAttribute.tcpip_nodelay, constants.VisaBoolean.true)
        return
    except Exception as exc:
        log.debug("VI_ATTR_TCPIP_NODELAY not settable through VISA (%s); trying the socket", exc)
    try:
        session = resource.visalib.sessions[resource.session]
        session.interface.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    except Exception as exc:
        log.debug("could not set TCP_NODELAY: %s", exc)


#: pyvisa-py's message for a transport whose Python package is missing -> the extra that installs it.
_TRANSPORT_EXTRAS = (("PyUSB", "usb", "USB (USBTMC)", "and libusb, plus a udev rule for the device on Linux"),
                     ("gpib", "gpib", "GPIB", "and linux-gpib or a vendor GPIB driver"))


def _raise_if_missing_transport(resource: str, exc: ValueError) -> None:
    """Turn pyvisa-py's 'Please install PyUSB …' into a one-line error naming labrig's extra."""
    text = str(exc)
    for marker, extra, what, more in _TRANSPORT_EXTRAS:
        if "install" in text.lower() and marker.lower() in text.lower():
            raise ConnectionFailed(
                f"{resource} needs pyvisa-py's {what} support ({marker}), which is not installed",
                f"pip install -e '.[{extra}]' ({more}), or use the LAN resource TCPIP0::<ip>::5025::SOCKET",
            ) from None


def reply_float(reply: str, command: str, connection: SCPIConnection) -> float:
    """An NR1/NR2/NR3 reply as a float, or BadReply naming the query."""
    if not _NRF.fullmatch(reply.strip()):
        raise connection._bad_reply(command, reply, "a number")
    return float(reply)


def reply_bool(reply: str, command: str, connection: SCPIConnection) -> bool:
    """A `0`/`1` (or `OFF`/`ON`) reply as a bool, or BadReply naming the query."""
    word = reply.strip().upper()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    raise connection._bad_reply(command, word, "0 or 1")


def parse_error_entry(reply: str, source: str = "instrument") -> tuple[int, str]:
    """Parse a SYST:ERR? reply such as `-222,"Data out of range"` into (code, message)."""
    match = _ERROR_ENTRY.fullmatch(reply.strip())
    if match is None:
        raise BadReply(
            f"{source} answered {ERROR_QUERY!r} with {_clip(reply)!r}, which is not an error-queue entry",
            "check that the resource is the right instrument and that nothing else talks to it, then retry",
        )
    return int(match.group(1)), match.group(2)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return _clip(text, 160)


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"
