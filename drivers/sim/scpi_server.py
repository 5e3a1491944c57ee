"""A loopback TCP server that puts any `handle(line) -> str | None` object on a raw SCPI socket.

pyvisa-py reaches it as `TCPIP0::127.0.0.1::<port>::SOCKET`, so drivers under test use the same code path as
with a real instrument on port 5025.  `faults` injects wire faults (delays, drops, junk, refused connects)
without touching the instrument's behaviour: a command that arrives before a drop still executes.

One client controls the instrument at a time: the first to send a message while no other live client holds
control.  Others are read-only if the handler offers sessions (their settings are refused with -203 in their
own error queue); a line longer than `MAX_LINE_BYTES` is discarded with -223.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

log = logging.getLogger("labrig.drivers.sim.scpi_server")

#: Reply sent instead of the real one when `Faults.garbage` is set: not ASCII, not a number, LF-terminated.
GARBAGE_REPLY = b"\xde\xad\xbe\xef#?!\x00junk\n"
#: Longest accepted message: room for DATA VOLATILE with 65 536 comma-separated points.
MAX_LINE_BYTES = 1 << 20
_RECV_BYTES = 65536


class LineHandler(Protocol):
    """Anything that executes one SCPI message and returns the reply (or None)."""

    def handle(self, line: str) -> str | None: ...


@dataclass
class Faults:
    """Wire faults, read by the server on every message; change the fields at any time.

    `delay_s`: wait this long before sending each reply (set it above the client timeout).
    `drop_at_command`: when the Nth message (a LF-terminated line) arrives after this field was set,
    counted across all connections, execute it, then close that connection without replying; the
    fault then clears itself so a reconnect succeeds (combine with `refuse` for an instrument that
    stays gone).
    `garbage`: answer every query with junk bytes (`GARBAGE_REPLY`) instead of the reply.
    `refuse`: close the listening socket so new connections are refused; open connections stay up.
    """

    delay_s: float = 0.0
    drop_at_command: int | None = None
    garbage: bool = False
    refuse: bool = False
    _on_change: Callable[[str], None] | None = field(default=None, repr=False, compare=False)

    def __setattr__(self, name: str, value: object) -> None:
        super().__setattr__(name, value)
        hook = self.__dict__.get("_on_change")
        if hook is not None and not name.startswith("_"):
            hook(name)


class SCPIServer:
    """Threaded loopback SCPI socket server: one daemon thread per connection, usable as a context manager."""

    def __init__(self, emulator: LineHandler, host: str = "127.0.0.1", port: int = 0) -> None:
        self.emulator = emulator
        self.host = host
        self._requested_port = port
        self._port: int | None = None
        self._lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._connections: set[socket.socket] = set()
        self._threads: list[threading.Thread] = []
        self._controller: socket.socket | None = None
        self._stopped = threading.Event()
        self._messages_since_drop_armed = 0
        self.messages_received = 0
        self.connections_accepted = 0
        self.faults = Faults()

    # ----- lifecycle -----------------------------------------------------------------------------

    def start(self) -> SCPIServer:
        """Bind, listen and start accepting; returns self so `SCPIServer(emu).start()` reads well."""
        self._stopped.clear()
        self._open_listener()
        thread = threading.Thread(target=self._accept_loop, name=f"scpi-accept-{self.port}", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def stop(self) -> None:
        """Stop accepting, close every connection and wait briefly for the threads to end."""
        self._stopped.set()
        self._close_listener()
        self.drop_connections()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()

    def drop_connections(self) -> int:
        """Cut every open connection now, as a pulled cable does; returns how many were cut."""
        with self._lock:
            connections = list(self._connections)
        for conn in connections:
            _shutdown(conn)
        return len(connections)

    def __enter__(self) -> SCPIServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        """The TCP port the server listens on (known after `start()`)."""
        if self._port is None:
            raise RuntimeError("SCPIServer.port is known only after start()")
        return self._port

    @property
    def thread_count(self) -> int:
        """Threads still tracked (finished connection threads are pruned)."""
        with self._lock:
            self._threads = [thread for thread in self._threads if thread.is_alive()]
            return len(self._threads)

    @property
    def resource(self) -> str:
        """The pyvisa resource string for this server."""
        return f"TCPIP0::{self.host}::{self.port}::SOCKET"

    @property
    def faults(self) -> Faults:
        """The live fault settings; assign a new `Faults` or change its fields."""
        return self._faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        old = self.__dict__.get("_faults")
        if old is not None:
            old._on_change = None
        self._faults = faults
        faults._on_change = self._fault_changed
        self._fault_changed("drop_at_command")
        self._fault_changed("refuse")

    # ----- faults --------------------------------------------------------------------------------

    def _fault_changed(self, name: str) -> None:
        if name == "drop_at_command":
            with self._lock:
                self._messages_since_drop_armed = 0
        elif name == "refuse" and self._port is not None and not self._stopped.is_set():
            if self._faults.refuse:
                self._close_listener()
            else:
                self._open_listener()

    def _should_drop(self) -> bool:
        with self._lock:
            self.messages_received += 1
            target = self._faults.drop_at_command
            if target is None:
                return False
            self._messages_since_drop_armed += 1
            if self._messages_since_drop_armed < target:
                return False
        self._faults.drop_at_command = None  # one shot; also resets the counter
        return True

    # ----- sockets -------------------------------------------------------------------------------

    def _open_listener(self) -> None:
        with self._lock:
            if self._listener is not None:
                return
            listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((self.host, self._port if self._port is not None else self._requested_port))
            listener.listen(16)
            self._port = listener.getsockname()[1]
            self._listener = listener

    def _close_listener(self) -> None:
        with self._lock:
            listener, self._listener = self._listener, None
        if listener is not None:
            _shutdown(listener)

    def _accept_loop(self) -> None:
        while not self._stopped.is_set():
            with self._lock:
                listener = self._listener
            if listener is None:
                time.sleep(0.01)
                continue
            try:
                ready, _, _ = select.select([listener], [], [], 0.05)
                if not ready:
                    continue
                conn, _ = listener.accept()
            except (OSError, ValueError):
                continue  # the listener was closed under us (refuse or stop)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._connections.add(conn)
                self.connections_accepted += 1
            thread = threading.Thread(target=self._serve, args=(conn,), name="scpi-conn", daemon=True)
            thread.start()
            with self._lock:
                self._threads = [alive for alive in self._threads if alive.is_alive()]
                self._threads.append(thread)

    def _serve(self, conn: socket.socket) -> None:
        """Read LF-terminated messages in linear time; an over-long line is dropped up to its LF."""
        buffer, scanned, discarding = bytearray(), 0, False
        session: object | None = None
        try:
            while not self._stopped.is_set():
                try:
                    chunk = conn.recv(_RECV_BYTES)
                except OSError:
                    return
                if not chunk:
                    return
                buffer += chunk
                while True:
                    end, resume = _message_end(buffer, scanned)
                    if end < 0:
                        break
                    raw = bytes(buffer[:end])
                    del buffer[:end + 1]
                    scanned = 0
                    if discarding:
                        discarding = False
                        continue
                    session = self._session(conn, session)
                    if not self._serve_line(conn, session, raw.decode("latin-1")):
                        return
                scanned = resume
                if len(buffer) > MAX_LINE_BYTES:
                    session = self._session(conn, session)
                    self._too_long(session)
                    buffer.clear()
                    scanned, discarding = 0, True
        finally:
            with self._lock:
                self._connections.discard(conn)
                if self._controller is conn:
                    self._controller = None
            _shutdown(conn)

    def _session(self, conn: socket.socket, session: object | None) -> object:
        """The handler session for this connection's next message: controller if nobody live holds control."""
        with self._lock:
            holder = self._controller
            if holder is not None and holder is not conn and not _alive(holder):
                holder = self._controller = None
            if holder is None:
                self._controller = holder = conn
        controller = holder is conn
        make = getattr(self.emulator, "session", None)
        if make is None:
            return self.emulator
        if controller:
            return make(controller=True)
        if session is None or getattr(session, "controller", False):
            session = make(controller=False)
            log.info("a second client connected while another controls the instrument: read-only")
        return session

    def _too_long(self, session: object) -> None:
        log.warning("discarding a message longer than %d bytes", MAX_LINE_BYTES)
        queue = getattr(self.emulator, "queue_error_in", None)
        if queue is not None and hasattr(session, "errors"):
            with self.emulator.lock:  # type: ignore[attr-defined]
                queue(session, -223)

    def _serve_line(self, conn: socket.socket, session: object, line: str) -> bool:
        """Execute one message and send its reply; False when the connection must close."""
        drop = self._should_drop()
        try:
            reply = session.handle(line.rstrip("\r"))  # type: ignore[attr-defined]
        except Exception:  # a broken emulator must not take the server down
            log.exception("emulator raised on %r", line)
            reply = None
        if drop:
            log.debug("fault: dropping the connection after %r", line)
            return False
        if reply is None:
            return True
        faults = self._faults
        if faults.delay_s > 0 and not _wait_unless_hung_up(conn, faults.delay_s):
            return False
        payload = GARBAGE_REPLY if faults.garbage else reply.encode("latin-1", "replace") + b"\n"
        try:
            conn.sendall(payload)
        except OSError:
            return False
        return True


def _message_end(buffer: bytearray, start: int) -> tuple[int, int]:
    """(index of the LF ending the message, searching from `start`; where to resume if there is none yet).

    Definite-length binary blocks (`#<n><length><bytes>`, whose bytes may contain LF) are skipped whole;
    resuming at an unfinished block keeps the scan linear in the message length.
    """
    position = start
    while True:
        end = buffer.find(b"\n", position)
        block = buffer.find(b"#", position, end if end >= 0 else len(buffer))
        if block < 0:
            return end, len(buffer)
        header = bytes(buffer[block + 1:block + 2])
        length = bytes(buffer[block + 2:block + 2 + int(header)]) if header.isdigit() else b""
        if header.isdigit() and header != b"0" and len(length) < int(header):
            return -1, block  # the block header itself is not complete yet
        if not (header.isdigit() and header != b"0" and length.isdigit()):
            position = block + 1
            continue
        position = block + 2 + int(header) + int(length)
        if position > len(buffer):
            return -1, block


def split_messages(data: bytes) -> list[str]:
    """The program messages in one END-terminated transfer (USBTMC EOM, VXI-11 END): a line feed also ends a
    message (IEEE 488.2: NL, END or both), except inside a definite-length binary block; CR before LF and
    empty messages are dropped."""
    buffer, messages = bytearray(data), []
    while buffer:
        end, _ = _message_end(buffer, 0)
        if end < 0:
            end = len(buffer)
        messages.append(bytes(buffer[:end]).decode("latin-1").rstrip("\r"))
        del buffer[:end + 1]
    return [message for message in messages if message.strip()]


def _alive(sock: socket.socket) -> bool:
    """False once the peer has closed `sock` (peeked without consuming data)."""
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) != b""
    except BlockingIOError:
        return True
    except OSError:
        return False


def _wait_unless_hung_up(conn: socket.socket, seconds: float) -> bool:
    """Sleep `seconds`, but return False as soon as the client closes the connection."""
    deadline = time.monotonic() + seconds
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            readable, _, _ = select.select([conn], [], [], min(remaining, 0.02))
        except (OSError, ValueError):
            return False  # closed under us (server stopping or the link cut)
        if readable and not _alive(conn):
            return False
        if readable:
            time.sleep(min(remaining, 0.02))  # pipelined data: keep waiting
    return True


def _shutdown(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass
