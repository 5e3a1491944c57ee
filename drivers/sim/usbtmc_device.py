"""The device side of USBTMC/USB488 (USBTMC 1.0 and its USB488 subclass) in front of any SCPI line handler.

It answers what a host's USBTMC driver sends: DEV_DEP_MSG_OUT transfers (12-byte header: MsgID 1, bTag,
bTagInverse, TransferSize, bmTransferAttributes bit 0 = EOM; data padded to 4 bytes), REQUEST_DEV_DEP_MSG_IN
(MsgID 2 with the most bytes the host wants) answered by DEV_DEP_MSG_IN transfers carrying the request's
bTag and EOM on the last one, and the class requests on the control endpoint (INITIATE_CLEAR and
CHECK_CLEAR_STATUS, INITIATE_ABORT_BULK_IN and CHECK_ABORT_BULK_IN_STATUS, GET_CAPABILITIES,
READ_STATUS_BYTE, REN_CONTROL, GO_TO_LOCAL, LOCAL_LOCKOUT).  A message (everything up to EOM) is one program
message for the handler; like a 488.2 bus, a reply is sent only when the host asks for it, so a new
message over an unread reply is -410 and a request with nothing to read is -420 (the handler's session
models both).  It knows nothing of pyusb: `drivers.sim.pyusb_backend` wires it to pyusb's backend API.
"""

from __future__ import annotations

import enum
import struct
import threading
import time
from dataclasses import dataclass

from labrig.drivers.sim.scpi_server import GARBAGE_REPLY, MAX_LINE_BYTES, Faults, LineHandler, split_messages

HEADER = struct.Struct("<BBBxIB3x")  # MsgID, bTag, bTagInverse, reserved, TransferSize, attributes, reserved
#: bulk endpoints' wMaxPacketSize (the 33220A is a full-speed USB 2.0 device)
BULK_PACKET_BYTES = 64


class MsgID(enum.IntEnum):
    """USBTMC Table 2 (and USB488's TRIGGER)."""

    DEV_DEP_MSG_OUT = 1
    REQUEST_DEV_DEP_MSG_IN = 2
    DEV_DEP_MSG_IN = 2
    VENDOR_SPECIFIC_OUT = 126
    REQUEST_VENDOR_SPECIFIC_IN = 127
    TRIGGER = 128


class Request(enum.IntEnum):
    """bRequest values of USBTMC Table 15 and USB488 Table 9."""

    INITIATE_ABORT_BULK_OUT = 1
    CHECK_ABORT_BULK_OUT_STATUS = 2
    INITIATE_ABORT_BULK_IN = 3
    CHECK_ABORT_BULK_IN_STATUS = 4
    INITIATE_CLEAR = 5
    CHECK_CLEAR_STATUS = 6
    GET_CAPABILITIES = 7
    INDICATOR_PULSE = 64
    READ_STATUS_BYTE = 128
    REN_CONTROL = 160
    GO_TO_LOCAL = 161
    LOCAL_LOCKOUT = 162


class Status(enum.IntEnum):
    """USBTMC_status values (USBTMC Table 16)."""

    SUCCESS = 0x01
    PENDING = 0x02
    FAILED = 0x80
    TRANSFER_NOT_IN_PROGRESS = 0x81
    SPLIT_NOT_IN_PROGRESS = 0x82
    SPLIT_IN_PROGRESS = 0x83


class TransferError(Exception):
    """A transfer the device cannot complete: `kind` is "stall" (protocol error), "timeout" or "gone"."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind


def capabilities() -> bytes:
    """GET_CAPABILITIES reply (24 bytes): USBTMC 1.00 and USB488 1.00; a 488.2 interface that accepts
    REN_CONTROL/GO_TO_LOCAL/LOCAL_LOCKOUT and TRIGGER; SCPI, SR1, RL1 and DT1."""
    reply = bytearray(24)
    reply[0] = Status.SUCCESS
    reply[2:4] = (0x0100).to_bytes(2, "little")   # bcdUSBTMC
    reply[4] = 0x00                                # not talk-only, not listen-only, no indicator pulse
    reply[5] = 0x00                                # does not end a Bulk-IN transfer on TermChar
    reply[12:14] = (0x0100).to_bytes(2, "little")  # bcdUSB488
    reply[14] = 0b111                              # 488.2 interface, REN/GTL/LLO, TRIGGER
    reply[15] = 0b1111                             # SCPI, SR1, RL1, DT1
    return bytes(reply)


@dataclass
class _PendingIn:
    """The Bulk-IN transfer the host asked for: its bTag, the byte limit, and the data once it is ready."""

    btag: int
    limit: int
    data: bytes | None = None
    ready_at: float = 0.0
    eom: bool = True


class USBTMCFunction:
    """One USBTMC interface of an instrument: bulk transfers and class requests in, transfers out.

    `faults` (the socket server's `Faults`): `delay_s` holds each reply back, `drop_at_command=N` executes
    the Nth message and then fails its transfer (a pipe error, as a cable glitch gives), `garbage` answers
    junk, `refuse` unplugs the device (every transfer fails until it is cleared).
    """

    def __init__(self, handler: LineHandler) -> None:
        self.handler = handler
        make = getattr(handler, "session", None)
        self._session: LineHandler = make(controller=True) if make is not None else handler
        self.faults = Faults()
        self._lock = threading.Condition()
        self._incoming = bytearray()
        self._unread: bytes | None = None  # the reply (or what is left of it) the host has not asked for
        self._pending: _PendingIn | None = None
        self._packets = bytearray()  # bytes of the Bulk-IN transfer under way, not yet read by the host
        self._short_packet_due = False
        self._last_btag_out = 0
        self._messages_since_drop_armed = 0
        self.messages_received = 0
        self.remote_enabled = False
        self.protocol_errors = 0
        self._notifications: list[bytes] = []  # Interrupt-IN notifications not yet read by the host
        self._discarding = False  # an over-long message is being dropped until its EOM

    # ----- bulk OUT ------------------------------------------------------------------------------

    def bulk_out(self, transfer: bytes) -> int:
        """One Bulk-OUT transfer from the host; returns the bytes accepted."""
        self._check_plugged()
        if len(transfer) < HEADER.size:
            raise self._stall(f"a {len(transfer)}-byte Bulk-OUT transfer is shorter than the USBTMC header")
        msg_id, btag, btag_inverse, size, attributes = HEADER.unpack_from(transfer)
        if btag == 0 or btag_inverse != (~btag & 0xFF):
            raise self._stall(f"bTag {btag} with bTagInverse {btag_inverse}")
        if msg_id == MsgID.DEV_DEP_MSG_OUT:
            payload = transfer[HEADER.size:HEADER.size + size]
            if len(payload) != size:
                raise self._stall(f"TransferSize {size} but {len(payload)} bytes followed the header")
            self._message_part(btag, payload, eom=bool(attributes & 0x01))
        elif msg_id == MsgID.REQUEST_DEV_DEP_MSG_IN:
            if size <= 0:
                raise self._stall("REQUEST_DEV_DEP_MSG_IN with a TransferSize of 0")
            self._request_in(btag, size)
        elif msg_id == MsgID.TRIGGER:
            self._execute("*TRG")
        else:
            raise self._stall(f"MsgID {msg_id} is not supported")
        return len(transfer)

    def _message_part(self, btag: int, payload: bytes, eom: bool) -> None:
        with self._lock:
            self._last_btag_out = btag
            discarding = self._discarding
            if not discarding:
                self._incoming += payload
            too_long = not discarding and len(self._incoming) > MAX_LINE_BYTES
            if too_long:  # as the socket server does: the message is discarded up to its end, -223
                self._incoming.clear()
            self._discarding = (discarding or too_long) and not eom
            message = bytes(self._incoming) if eom and not (discarding or too_long) else None
            if eom:
                self._incoming = bytearray()
        if too_long:
            self._queue_error(-223)
        if message is None:
            return
        drop = self._should_drop()
        for text in split_messages(message):
            self._execute(text)
        if drop:
            with self._lock:
                self._unread = None
            raise TransferError("stall", "the transfer failed on the wire (fault: dropped transfer)")

    def _execute(self, text: str) -> None:
        """Run one program message; an unread reply is discarded with -410 first (IEEE 488.2 6.3.2.3)."""
        with self._lock:
            self.messages_received += 1
            interrupted, self._unread = self._unread is not None, None
        if interrupted:
            self._queue_error(-410)
        reply = self._session.handle(text)
        if reply is not None:
            data = GARBAGE_REPLY if self.faults.garbage else reply.encode("latin-1", "replace") + b"\n"
            with self._lock:
                self._unread = data

    def _request_in(self, btag: int, limit: int) -> None:
        """REQUEST_DEV_DEP_MSG_IN: the reply (if any) becomes the next Bulk-IN transfer, else -420."""
        with self._lock:
            data, self._unread = self._unread, None
            pending = _PendingIn(btag, limit)
            if data is not None:
                pending.data = data[:limit]
                pending.eom = len(data) <= limit
                self._unread = data[limit:] or None  # the rest waits for the next request
                pending.ready_at = time.monotonic() + self.faults.delay_s
            self._pending = pending
            self._lock.notify_all()
        if data is None:
            self._queue_error(-420)  # asked to talk with nothing to say: the host's read will time out

    def _queue_error(self, code: int) -> None:
        queue = getattr(self.handler, "queue_error_in", None)
        lock = getattr(self.handler, "lock", None)
        if queue is None or lock is None:
            return
        with lock:
            queue(self._session, code)

    # ----- bulk IN -------------------------------------------------------------------------------

    def bulk_in(self, size: int, timeout_s: float | None) -> bytes:
        """One Bulk-IN read of up to `size` bytes; waits (the device NAKs) until data is ready or timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._lock:
            while True:
                self._check_plugged()
                if self._short_packet_due:  # the short packet that ends an aborted transfer
                    self._short_packet_due = False
                    return b""
                if self._packets:
                    return self._next_packets(size)
                pending = self._pending
                now = time.monotonic()
                if pending is not None and pending.data is not None and pending.ready_at <= now:
                    self._packets = bytearray(self._transfer(pending))
                    continue
                wake = pending.ready_at if pending is not None and pending.data is not None else None
                if deadline is not None:
                    wake = deadline if wake is None else min(wake, deadline)
                    if now >= deadline:
                        raise TransferError("timeout", "no Bulk-IN data within the timeout")
                self._lock.wait(None if wake is None else max(0.0, wake - now))

    def _transfer(self, pending: _PendingIn) -> bytes:
        """The DEV_DEP_MSG_IN transfer: header with the request's bTag, the data, EOM if it ends the reply."""
        assert pending.data is not None
        self._pending = None
        data = pending.data
        header = HEADER.pack(MsgID.DEV_DEP_MSG_IN, pending.btag, ~pending.btag & 0xFF, len(data), int(pending.eom))
        return header + data + b"\0" * ((4 - len(data)) % 4)

    def _next_packets(self, size: int) -> bytes:
        """Hand out up to `size` bytes of the transfer under way (whole packets, as a host controller does)."""
        size = max(size - size % BULK_PACKET_BYTES, BULK_PACKET_BYTES)
        out, self._packets = bytes(self._packets[:size]), self._packets[size:]
        return out

    def interrupt_in(self, size: int, timeout_s: float | None) -> bytes:
        """One Interrupt-IN read: the oldest notification (READ_STATUS_BYTE's), or a timeout."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._lock:
            while True:
                self._check_plugged()
                if self._notifications:
                    return self._notifications.pop(0)[:size]
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    raise TransferError("timeout", "no Interrupt-IN notification within the timeout")
                self._lock.wait(None if deadline is None else deadline - now)

    # ----- control endpoint ----------------------------------------------------------------------

    def control_in(self, request: int, value: int, index: int, length: int) -> bytes:
        """A class request with a data stage to the host (all USBTMC/USB488 requests are IN)."""
        self._check_plugged()
        if request == Request.GET_CAPABILITIES:
            reply = capabilities()
        elif request == Request.INITIATE_CLEAR:
            reply = bytes([self._clear()])
        elif request == Request.CHECK_CLEAR_STATUS:
            reply = bytes([Status.SUCCESS, 0])  # cleared at once; bit 0 (Bulk-IN FIFO has data) is 0
        elif request == Request.INITIATE_ABORT_BULK_IN:
            reply = bytes([self._abort_in(value & 0xFF), value & 0xFF])
        elif request == Request.CHECK_ABORT_BULK_IN_STATUS:
            reply = bytes([Status.SUCCESS, 0, 0, 0]) + (0).to_bytes(4, "little")
        elif request == Request.INITIATE_ABORT_BULK_OUT:
            reply = bytes([self._abort_out(value & 0xFF), value & 0xFF])
        elif request == Request.CHECK_ABORT_BULK_OUT_STATUS:
            reply = bytes([Status.SUCCESS, 0, 0, 0]) + (0).to_bytes(4, "little")
        elif request == Request.READ_STATUS_BYTE:
            # USB488 4.3.1: with an Interrupt-IN endpoint (this device has one) the control reply's status
            # byte field is 0 and the byte itself comes as a notification: bNotify1 = 0x80 | bTag, bNotify2 = STB
            btag = value & 0x7F
            if not 2 <= btag <= 127:
                reply = bytes([Status.FAILED, btag, 0])
            else:
                with self._lock:
                    self._notifications.append(bytes([0x80 | btag, self.status_byte()]))
                    self._lock.notify_all()
                reply = bytes([Status.SUCCESS, btag, 0])
        elif request in (Request.REN_CONTROL, Request.GO_TO_LOCAL, Request.LOCAL_LOCKOUT):
            if request == Request.REN_CONTROL:
                self.remote_enabled = bool(value & 0xFF)
            elif request == Request.GO_TO_LOCAL:
                self._execute_quietly("SYST:COMM:RLST LOC")
            reply = bytes([Status.SUCCESS])
        elif request == Request.INDICATOR_PULSE:
            reply = bytes([Status.FAILED])  # not offered in GET_CAPABILITIES
        else:
            raise self._stall(f"class request {request} is not a USBTMC request")
        return reply[:length]

    def status_byte(self) -> int:
        """The IEEE 488.2 status byte, as `*STB?` would read it, without touching the message exchange."""
        status = getattr(self.handler, "status_byte", None)
        lock = getattr(self.handler, "lock", None)
        if status is None:
            return 0
        if lock is None:
            return int(status())
        with lock:
            return int(status())

    def _execute_quietly(self, text: str) -> None:
        handle = getattr(self.handler, "handle", None)
        if handle is not None:
            handle(text)

    def _clear(self) -> int:
        """INITIATE_CLEAR: the input and output buffers are emptied (a 488.2 device clear)."""
        with self._lock:
            self._incoming.clear()
            self._pending = None
            self._packets.clear()
            self._short_packet_due = False
            self._unread = None
            self._lock.notify_all()
        return Status.SUCCESS

    def _abort_in(self, btag: int) -> int:
        """INITIATE_ABORT_BULK_IN for `btag`: the transfer is dropped and ended by a short packet."""
        with self._lock:
            pending = self._pending
            if pending is None and not self._packets:
                return Status.TRANSFER_NOT_IN_PROGRESS
            if pending is not None and pending.btag != btag:
                return Status.FAILED
            self._pending = None
            self._packets.clear()
            self._short_packet_due = True
            self._lock.notify_all()
        return Status.SUCCESS

    def _abort_out(self, btag: int) -> int:
        with self._lock:
            if not self._incoming:
                return Status.TRANSFER_NOT_IN_PROGRESS
            if btag != self._last_btag_out:
                return Status.FAILED
            self._incoming.clear()
        return Status.SUCCESS

    # ----- faults --------------------------------------------------------------------------------

    @property
    def plugged(self) -> bool:
        return not self.faults.refuse

    def _check_plugged(self) -> None:
        if self.faults.refuse:
            raise TransferError("gone", "the device was unplugged")

    def _should_drop(self) -> bool:
        with self._lock:
            target = self.faults.drop_at_command
            if target is None:
                self._messages_since_drop_armed = 0
                return False
            self._messages_since_drop_armed += 1
            if self._messages_since_drop_armed < target:
                return False
            self._messages_since_drop_armed = 0
        self.faults.drop_at_command = None
        return True

    def _stall(self, detail: str) -> TransferError:
        self.protocol_errors += 1
        return TransferError("stall", detail)
