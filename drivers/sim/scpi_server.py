"""A loopback TCP server that puts any `handle(line) -> str | None` object on a raw SCPI socket.

pyvisa-py reaches it as `TCPIP0::127.0.0.1::<port>::SOCKET`, so drivers under test use the same code path as
with a real instrument on port 5025.  `faults` injects wire faults (delays, drops, junk, refused connects)
without touching the instrument's behaviour: a command that arrives before a drop still executes.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

log = logging.getLogger("labrig.drivers.sim.scpi_server")

#: Reply sent instead of the real one when `Faults.garbage` is set: not ASCII, not a number, LF-terminated.
GARBAGE_REPLY = b"\xde\xad\xbe\xef#?!\x00junk\n"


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
        self._stopped = threading.Event()
        self._messages_since_drop_armed = 0
        self.messages_received = 0
        self.connections_accepted = 0
        self.faults = Faults()

    # ----- lifecycle -----------------------------------------------------------------------------

    def start(self) -> "SCPIServer":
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

    def __enter__(self) -> "SCPIServer":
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
            self._threads.append(thread)

    def _serve(self, conn: socket.socket) -> None:
        buffer = b""
        try:
            while not self._stopped.is_set():
                try:
                    chunk = conn.recv(4096)
                except OSError:
                    return
                if not chunk:
                    return
                buffer += chunk
                while b"\n" in buffer:
                    raw, buffer = buffer.split(b"\n", 1)
                    if not self._serve_line(conn, raw.decode("latin-1")):
                        return
        finally:
            with self._lock:
                self._connections.discard(conn)
            _shutdown(conn)

    def _serve_line(self, conn: socket.socket, line: str) -> bool:
        """Execute one message and send its reply; False when the connection must close."""
        drop = self._should_drop()
        try:
            reply = self.emulator.handle(line.rstrip("\r"))
        except Exception:  # a broken emulator must not take the server down
            log.exception("emulator raised on %r", line)
            reply = None
        if drop:
            log.debug("fault: dropping the connection after %r", line)
            return False
        if reply is None:
            return True
        faults = self._faults
        if faults.delay_s > 0:
            time.sleep(faults.delay_s)
        payload = GARBAGE_REPLY if faults.garbage else reply.encode("latin-1", "replace") + b"\n"
        try:
            conn.sendall(payload)
        except OSError:
            return False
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
