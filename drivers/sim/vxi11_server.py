"""VXI-11 (TCP/IP Instrument Protocol) in front of any SCPI line handler: portmapper, core and abort channels.

pyvisa-py reaches it as `TCPIP0::<host>::inst0::INSTR` (GETPORT on the portmapper, TCP port 111, then the
core channel) or, without a portmapper, `TCPIP0::<host>,<core port>::inst0::INSTR`.  Core channel
(program 0x0607AF version 1): create_link, device_write (OP_FLAG_END ends a message), device_read (reason
bits REQCNT/CHR/END; io_timeout when nothing is to be read), device_readstb, device_trigger,
device_clear, device_remote/local, device_lock/unlock (exclusive: other links wait lock_timeout, then
error 11), device_enable_srq, destroy_link; create_intr_chan is not supported (no service requests).
Abort channel (0x0607B0): device_abort.  As on a real VXI-11 instrument every link may send anything;
only a device lock keeps others out.  Faults as on the socket server: `delay_s`, `drop_at_command`
(executed, then the connection is closed unanswered), `garbage`, `refuse` (listeners closed).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from labrig.drivers.sim.oncrpc import Connection, Packer, Program, RPCServer, Unpacker, portmapper
from labrig.drivers.sim.scpi_server import GARBAGE_REPLY, MAX_LINE_BYTES, Faults, LineHandler, split_messages

CORE_PROG, CORE_VERS = 0x0607AF, 1
ABORT_PROG, ABORT_VERS = 0x0607B0, 1
CREATE_LINK, DEVICE_WRITE, DEVICE_READ, DEVICE_READSTB, DEVICE_TRIGGER = 10, 11, 12, 13, 14
DEVICE_CLEAR, DEVICE_REMOTE, DEVICE_LOCAL, DEVICE_LOCK, DEVICE_UNLOCK = 15, 16, 17, 18, 19
DEVICE_ENABLE_SRQ, DEVICE_DOCMD, DESTROY_LINK, CREATE_INTR_CHAN, DESTROY_INTR_CHAN = 20, 22, 23, 25, 26
DEVICE_ABORT = 1
# errors (VXI-11 B.5.2)
NO_ERROR, SYNTAX_ERROR, DEVICE_NOT_ACCESSIBLE, INVALID_LINK, PARAMETER_ERROR = 0, 1, 3, 4, 5
OPERATION_NOT_SUPPORTED, OUT_OF_RESOURCES, DEVICE_LOCKED, NO_LOCK_HELD = 8, 9, 11, 12
IO_TIMEOUT, IO_ERROR, ABORT = 15, 17, 23
OP_FLAG_WAIT_LOCK, OP_FLAG_END, OP_FLAG_TERMCHAR_SET = 1, 8, 128
RX_REQCNT, RX_CHR, RX_END = 1, 2, 4
#: Largest device_write the server takes in one call (create_link's maxRecvSize).
MAX_RECV_SIZE = 1 << 20
MAX_LINKS = 16
DEVICE_NAMES = ("inst0",)


@dataclass
class Link:
    """One create_link: the client's connection, its partial message and its unread reply."""

    lid: int
    connection: Connection
    device: str
    incoming: bytearray = field(default_factory=bytearray)
    unread: bytes | None = None
    ready_at: float = 0.0
    discarding: bool = False  # an over-long message is being dropped until its END


class VXI11Server:
    """Serves `handler` over VXI-11 on loopback: `start()`, `resource`, `faults`, `stop()`."""

    def __init__(self, handler: LineHandler, host: str = "127.0.0.1", portmap_port: int | None = 111,
                 core_port: int = 0) -> None:
        self.handler = handler
        make = getattr(handler, "session", None)
        self._session: LineHandler = make(controller=True) if make is not None else handler
        self.host = host
        self.faults = Faults()
        self._device = threading.Condition()
        self._links: dict[int, Link] = {}
        self._lock_holder: int | None = None
        self._next_lid = itertools.count(1)
        self._messages_since_drop_armed = 0
        self.messages_received = 0
        self.core = RPCServer([self._core_program()], host, core_port, on_close=self._connection_closed,
                              before_reply=self._before_reply)
        self.abort = RPCServer([Program(ABORT_PROG, ABORT_VERS, {DEVICE_ABORT: self._device_abort})], host, 0)
        self.portmap = (RPCServer([portmapper(self._ports)], host, portmap_port)
                        if portmap_port is not None else None)
        self._drop_next_reply: set[Connection] = set()

    # ----- lifecycle -----------------------------------------------------------------------------

    def start(self) -> VXI11Server:
        """Start the core and abort channels, then the portmapper (which may need port 111: OSError if not)."""
        self.core.start()
        self.abort.start()
        if self.portmap is not None:
            try:
                self.portmap.start()
            except OSError:
                self.core.stop()
                self.abort.stop()
                raise
        return self

    def stop(self) -> None:
        for server in (self.portmap, self.core, self.abort):
            if server is not None:
                server.stop()

    def __enter__(self) -> VXI11Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def resource(self) -> str:
        """`TCPIP0::<host>::inst0::INSTR` with a portmapper, else the portmapper-free `<host>,<port>` form."""
        if self.portmap is not None:
            return f"TCPIP0::{self.host}::inst0::INSTR"
        return f"TCPIP0::{self.host},{self.core.port}::inst0::INSTR"

    @property
    def links(self) -> int:
        with self._device:
            return len(self._links)

    def refuse(self, refused: bool) -> None:
        """Close (or reopen) every listener, as an instrument that drops off the network."""
        self.faults.refuse = refused
        for server in (self.portmap, self.core, self.abort):
            if server is not None:
                (server.close_listener if refused else server.open_listener)()

    def drop_connections(self) -> int:
        return sum(server.drop_connections() for server in (self.portmap, self.core, self.abort) if server)

    def _ports(self) -> dict[tuple[int, int], int]:
        if self.faults.refuse:
            return {}
        return {(CORE_PROG, CORE_VERS): self.core.port, (ABORT_PROG, ABORT_VERS): self.abort.port}

    # ----- the core channel ----------------------------------------------------------------------

    def _core_program(self) -> Program:
        return Program(CORE_PROG, CORE_VERS, {
            CREATE_LINK: self._create_link, DEVICE_WRITE: self._device_write, DEVICE_READ: self._device_read,
            DEVICE_READSTB: self._device_readstb,
            DEVICE_TRIGGER: self._generic(lambda link: self._execute(link, "*TRG")),
            DEVICE_CLEAR: self._generic(self._clear), DEVICE_REMOTE: self._generic(lambda link: None),
            DEVICE_LOCAL: self._generic(lambda link: self._execute(link, "SYST:COMM:RLST LOC", reply=False)),
            DEVICE_LOCK: self._device_lock, DEVICE_UNLOCK: self._device_unlock,
            DEVICE_ENABLE_SRQ: self._enable_srq, DEVICE_DOCMD: self._not_supported,
            DESTROY_LINK: self._destroy_link, CREATE_INTR_CHAN: self._not_supported,
            DESTROY_INTR_CHAN: self._not_supported,
        })

    def _create_link(self, args: Unpacker, connection: Connection) -> bytes:
        args.i32()  # clientId
        lock_device, lock_timeout_ms, device = args.boolean(), args.u32(), args.string(64)
        reply = Packer()
        if device.lower() not in DEVICE_NAMES:
            return reply.i32(DEVICE_NOT_ACCESSIBLE).i32(0).u32(0).u32(0).encoded()
        with self._device:
            if len(self._links) >= MAX_LINKS:
                return reply.i32(OUT_OF_RESOURCES).i32(0).u32(0).u32(0).encoded()
            link = Link(next(self._next_lid), connection, device)
            self._links[link.lid] = link
        if lock_device and not self._acquire(link, lock_timeout_ms):
            with self._device:
                del self._links[link.lid]
            return reply.i32(DEVICE_LOCKED).i32(0).u32(0).u32(0).encoded()
        return reply.i32(NO_ERROR).i32(link.lid).u32(self.abort.port).u32(MAX_RECV_SIZE).encoded()

    def _device_write(self, args: Unpacker, connection: Connection) -> bytes:
        lid, _io_timeout_ms, lock_timeout_ms, flags = args.i32(), args.u32(), args.u32(), args.i32()
        data = args.opaque(MAX_RECV_SIZE)  # taken at once: the io_timeout never runs out here
        link, error = self._usable(lid, connection, flags, lock_timeout_ms)
        if link is None:
            return Packer().i32(error).u32(0).encoded()
        end = bool(flags & OP_FLAG_END)
        with self._device:
            discarding = link.discarding
            if not discarding:
                link.incoming += data
            too_long = not discarding and len(link.incoming) > MAX_LINE_BYTES
            if too_long:  # as the socket server does: the message is discarded up to its end, -223
                link.incoming.clear()
            link.discarding = (discarding or too_long) and not end
            message = bytes(link.incoming) if end and not (discarding or too_long) else None
            if end:
                link.incoming = bytearray()
        if too_long:
            self._queue_error(-223)
        if message is None:
            return Packer().i32(NO_ERROR).u32(len(data)).encoded()
        if self._should_drop():
            self._drop_next_reply.add(connection)
        for text in split_messages(message):
            self._execute(link, text)
        return Packer().i32(NO_ERROR).u32(len(data)).encoded()

    def _device_read(self, args: Unpacker, connection: Connection) -> bytes:
        lid, request_size, io_timeout_ms, lock_timeout_ms = args.i32(), args.u32(), args.u32(), args.u32()
        flags, term_char = args.i32(), args.i32() & 0xFF
        link, error = self._usable(lid, connection, flags, lock_timeout_ms)
        if link is None:
            return Packer().i32(error).i32(0).opaque(b"").encoded()
        deadline = time.monotonic() + io_timeout_ms / 1000
        with self._device:
            if link.unread is None:
                self._queue_error(-420)
            while link.unread is None or link.ready_at > time.monotonic():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return Packer().i32(IO_TIMEOUT).i32(0).opaque(b"").encoded()
                wake = remaining if link.unread is None else min(remaining, link.ready_at - time.monotonic())
                self._device.wait(max(0.0, wake))
            data = link.unread
            limit = max(1, request_size)
            reason = 0
            if flags & OP_FLAG_TERMCHAR_SET and term_char in data[:limit]:
                limit = data.index(term_char) + 1
                reason |= RX_CHR
            chunk, rest = data[:limit], data[limit:]
            link.unread = rest or None
            if not rest:
                reason |= RX_END
            elif not reason & RX_CHR:
                reason |= RX_REQCNT
        return Packer().i32(NO_ERROR).i32(reason).opaque(chunk).encoded()

    def _device_readstb(self, args: Unpacker, connection: Connection) -> bytes:
        lid, flags, lock_timeout_ms = args.i32(), args.i32(), args.u32()
        args.u32()
        link, error = self._usable(lid, connection, flags, lock_timeout_ms)
        if link is None:
            return Packer().i32(error).u32(0).encoded()
        status = getattr(self.handler, "status_byte", None)
        lock = getattr(self.handler, "lock", None)
        stb = 0
        if status is not None and lock is not None:
            with lock:
                stb = int(status())
        return Packer().i32(NO_ERROR).u32(stb).encoded()

    def _generic(self, action: Callable[[Link], object]) -> Callable[[Unpacker, Connection], bytes]:
        """A Device_GenericParms procedure (lid, flags, lock_timeout, io_timeout) -> Device_Error."""

        def procedure(args: Unpacker, connection: Connection) -> bytes:
            lid, flags, lock_timeout_ms = args.i32(), args.i32(), args.u32()
            args.u32()
            link, error = self._usable(lid, connection, flags, lock_timeout_ms)
            if link is None:
                return Packer().i32(error).encoded()
            action(link)
            return Packer().i32(NO_ERROR).encoded()

        return procedure

    def _device_lock(self, args: Unpacker, connection: Connection) -> bytes:
        lid, flags, lock_timeout_ms = args.i32(), args.i32(), args.u32()
        link = self._own_link(lid, connection)
        if link is None:
            return Packer().i32(INVALID_LINK).encoded()
        wait = lock_timeout_ms if flags & OP_FLAG_WAIT_LOCK else 0
        return Packer().i32(NO_ERROR if self._acquire(link, wait) else DEVICE_LOCKED).encoded()

    def _device_unlock(self, args: Unpacker, connection: Connection) -> bytes:
        link = self._own_link(args.i32(), connection)
        if link is None:
            return Packer().i32(INVALID_LINK).encoded()
        with self._device:
            if self._lock_holder != link.lid:
                return Packer().i32(NO_LOCK_HELD).encoded()
            self._lock_holder = None
            self._device.notify_all()
        return Packer().i32(NO_ERROR).encoded()

    def _enable_srq(self, args: Unpacker, connection: Connection) -> bytes:
        link = self._own_link(args.i32(), connection)
        args.boolean()
        args.opaque(40)
        return Packer().i32(NO_ERROR if link is not None else INVALID_LINK).encoded()

    def _not_supported(self, args: Unpacker, connection: Connection) -> bytes:
        return Packer().i32(OPERATION_NOT_SUPPORTED).encoded()

    def _destroy_link(self, args: Unpacker, connection: Connection) -> bytes:
        link = self._own_link(args.i32(), connection)
        if link is None:
            return Packer().i32(INVALID_LINK).encoded()
        self._forget(link)
        return Packer().i32(NO_ERROR).encoded()

    def _device_abort(self, args: Unpacker, connection: Connection) -> bytes:
        with self._device:
            link = self._links.get(args.i32())
            if link is None:
                return Packer().i32(INVALID_LINK).encoded()
            link.incoming.clear()
            link.unread = None
            self._device.notify_all()
        return Packer().i32(NO_ERROR).encoded()

    # ----- helpers -------------------------------------------------------------------------------

    def _own_link(self, lid: int, connection: Connection) -> Link | None:
        with self._device:
            link = self._links.get(lid)
        return link if link is not None and link.connection is connection else None

    def _usable(self, lid: int, connection: Connection, flags: int, lock_timeout_ms: int) -> tuple[Link | None, int]:
        """The caller's link, once no other link holds the device lock (waiting lock_timeout if asked)."""
        link = self._own_link(lid, connection)
        if link is None:
            return None, INVALID_LINK
        deadline = time.monotonic() + (lock_timeout_ms / 1000 if flags & OP_FLAG_WAIT_LOCK else 0)
        with self._device:
            while self._lock_holder not in (None, link.lid):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None, DEVICE_LOCKED
                self._device.wait(remaining)
        return link, NO_ERROR

    def _acquire(self, link: Link, wait_ms: int) -> bool:
        deadline = time.monotonic() + wait_ms / 1000
        with self._device:
            while self._lock_holder not in (None, link.lid):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._device.wait(remaining)
            self._lock_holder = link.lid
        return True

    def _execute(self, link: Link, text: str, reply: bool = True) -> None:
        """Run one program message for `link`; an unread reply is discarded with -410 first."""
        with self._device:
            self.messages_received += 1
            interrupted, link.unread = link.unread is not None, None
        if interrupted:
            self._queue_error(-410)
        answer = self._session.handle(text)
        if answer is None or not reply:
            return
        data = GARBAGE_REPLY if self.faults.garbage else answer.encode("latin-1", "replace") + b"\n"
        with self._device:
            link.unread, link.ready_at = data, time.monotonic() + self.faults.delay_s
            self._device.notify_all()

    def _clear(self, link: Link) -> None:
        with self._device:
            link.incoming.clear()
            link.unread = None
            self._device.notify_all()

    def _queue_error(self, code: int) -> None:
        queue = getattr(self.handler, "queue_error_in", None)
        lock = getattr(self.handler, "lock", None)
        if queue is not None and lock is not None:
            with lock:
                queue(self._session, code)

    def _forget(self, link: Link) -> None:
        with self._device:
            self._links.pop(link.lid, None)
            if self._lock_holder == link.lid:
                self._lock_holder = None
            self._device.notify_all()

    def _connection_closed(self, connection: Connection) -> None:
        """A client that goes away loses its links (and any lock they held)."""
        self._drop_next_reply.discard(connection)
        with self._device:
            gone = [link for link in self._links.values() if link.connection is connection]
        for link in gone:
            self._forget(link)

    def _before_reply(self, connection: Connection, prog: int, proc: int) -> bool:
        if connection in self._drop_next_reply:
            self._drop_next_reply.discard(connection)
            return False
        return True

    def _should_drop(self) -> bool:
        with self._device:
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
