"""ONC RPC version 2 over TCP (RFC 5531) with XDR (RFC 4506), server side, on the standard library only.

Enough for VXI-11 and its portmapper: record marking (4-byte fragment headers, top bit = last fragment),
CALL bodies with AUTH_NONE/AUTH_SYS credentials (accepted, not checked), and MSG_ACCEPTED replies with
SUCCESS, PROG_UNAVAIL, PROG_MISMATCH, PROC_UNAVAIL or GARBAGE_ARGS.  Every byte read is hostile until
checked: a record is capped at `MAX_RECORD_BYTES`, and a malformed one closes that connection only.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("labrig.drivers.sim.oncrpc")

MAX_RECORD_BYTES = 4 << 20
CALL, REPLY = 0, 1
MSG_ACCEPTED = 0
SUCCESS, PROG_UNAVAIL, PROG_MISMATCH, PROC_UNAVAIL, GARBAGE_ARGS = 0, 1, 2, 3, 4
RPC_VERSION = 2
PMAP_PROG, PMAP_VERS, PMAPPROC_NULL, PMAPPROC_GETPORT = 100000, 2, 0, 3
IPPROTO_TCP = 6


class XDRError(ValueError):
    """Arguments that do not decode (GARBAGE_ARGS)."""


class Unpacker:
    """XDR decoding of one call's arguments."""

    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def _take(self, count: int) -> bytes:
        if count < 0 or self.pos + count > len(self.data):
            raise XDRError("the call's arguments end early")
        chunk = self.data[self.pos:self.pos + count]
        self.pos += count
        return chunk

    def u32(self) -> int:
        return int(struct.unpack(">I", self._take(4))[0])

    def i32(self) -> int:
        return int(struct.unpack(">i", self._take(4))[0])

    def boolean(self) -> bool:
        return self.u32() != 0

    def opaque(self, limit: int = MAX_RECORD_BYTES) -> bytes:
        size = self.u32()
        if size > limit:
            raise XDRError(f"opaque of {size} bytes exceeds {limit}")
        data = self._take(size)
        self._take((4 - size % 4) % 4)
        return data

    def string(self, limit: int = 256) -> str:
        return self.opaque(limit).decode("latin-1")


class Packer:
    """XDR encoding of a reply's results."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def u32(self, value: int) -> Packer:
        self.parts.append(struct.pack(">I", value & 0xFFFFFFFF))
        return self

    def i32(self, value: int) -> Packer:
        self.parts.append(struct.pack(">i", value))
        return self

    def opaque(self, data: bytes) -> Packer:
        self.u32(len(data))
        self.parts.append(data + b"\0" * ((4 - len(data) % 4) % 4))
        return self

    def encoded(self) -> bytes:
        return b"".join(self.parts)


#: (arguments, connection) -> XDR-encoded results; the connection identifies the client (for links).
Procedure = Callable[[Unpacker, "Connection"], bytes]


@dataclass
class Program:
    """One RPC program version: its number, version and procedures."""

    number: int
    version: int
    procedures: dict[int, Procedure]


class Connection:
    """One client's TCP connection (a key for per-connection state such as VXI-11 links)."""

    def __init__(self, sock: socket.socket, server: RPCServer) -> None:
        self.sock, self.server = sock, server
        self.closed = threading.Event()

    def close(self) -> None:
        self.closed.set()
        _shutdown(self.sock)


class RPCServer:
    """A threaded ONC RPC server on one TCP port, serving some programs; `on_close(connection)` is called
    when a client goes away (a VXI-11 server destroys that client's links)."""

    def __init__(self, programs: list[Program], host: str = "127.0.0.1", port: int = 0,
                 on_close: Callable[[Connection], None] | None = None,
                 before_reply: Callable[[Connection, int, int], bool] | None = None) -> None:
        self.programs = {(p.number, p.version): p for p in programs}
        self.host, self._requested_port = host, port
        self.on_close = on_close
        #: (connection, program, procedure) -> False to close the connection instead of replying (faults)
        self.before_reply = before_reply
        self._listener: socket.socket | None = None
        self._lock = threading.Lock()
        self._connections: set[Connection] = set()
        self._threads: list[threading.Thread] = []
        self._stopped = threading.Event()
        self.port = 0

    def start(self) -> RPCServer:
        self._stopped.clear()
        self.open_listener()
        thread = threading.Thread(target=self._accept_loop, name=f"rpc-accept-{self.port}", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stopped.set()
        self.close_listener()
        self.drop_connections()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()

    def open_listener(self) -> None:
        with self._lock:
            if self._listener is not None:
                return
            listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((self.host, self.port or self._requested_port))
            listener.listen(16)
            self.port = listener.getsockname()[1]
            self._listener = listener

    def close_listener(self) -> None:
        with self._lock:
            listener, self._listener = self._listener, None
        if listener is not None:
            _shutdown(listener)

    def drop_connections(self) -> int:
        with self._lock:
            connections = list(self._connections)
        for connection in connections:
            connection.close()
        return len(connections)

    def _accept_loop(self) -> None:
        while not self._stopped.is_set():
            with self._lock:
                listener = self._listener
            if listener is None:
                self._stopped.wait(0.01)
                continue
            try:
                ready, _, _ = select.select([listener], [], [], 0.05)
                if not ready:
                    continue
                sock, _ = listener.accept()
            except (OSError, ValueError):
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            connection = Connection(sock, self)
            with self._lock:
                self._connections.add(connection)
            thread = threading.Thread(target=self._serve, args=(connection,), name="rpc-conn", daemon=True)
            thread.start()
            with self._lock:
                self._threads = [alive for alive in self._threads if alive.is_alive()]
                self._threads.append(thread)

    def _serve(self, connection: Connection) -> None:
        try:
            while not self._stopped.is_set():
                record = _read_record(connection.sock)
                if record is None:
                    return
                reply = self._dispatch(record, connection)
                if reply is None:
                    return
                connection.sock.sendall(struct.pack(">I", 0x80000000 | len(reply)) + reply)
        except (OSError, XDRError) as exc:
            log.debug("RPC connection closed: %s", exc)
        finally:
            with self._lock:
                self._connections.discard(connection)
            connection.close()
            if self.on_close is not None:
                self.on_close(connection)

    def _dispatch(self, record: bytes, connection: Connection) -> bytes | None:
        call = Unpacker(record)
        xid, msg_type = call.u32(), call.u32()
        if msg_type != CALL:
            raise XDRError(f"message type {msg_type} is not a CALL")
        rpcvers, prog, vers, proc = call.u32(), call.u32(), call.u32(), call.u32()
        for _ in ("credentials", "verifier"):  # (flavour, body): AUTH_NONE or AUTH_SYS, not checked
            call.u32()
            call.opaque(400)
        head = Packer().u32(xid).u32(REPLY).u32(MSG_ACCEPTED).u32(0).opaque(b"")  # verifier AUTH_NONE
        if rpcvers != RPC_VERSION:
            raise XDRError(f"RPC version {rpcvers}")
        program = self.programs.get((prog, vers))
        if program is None:
            versions = sorted(v for p, v in self.programs if p == prog)
            if versions:
                return head.u32(PROG_MISMATCH).u32(versions[0]).u32(versions[-1]).encoded()
            return head.u32(PROG_UNAVAIL).encoded()
        procedure = program.procedures.get(proc)
        if procedure is None:
            return head.u32(PROC_UNAVAIL).encoded()
        try:
            results = procedure(call, connection)
        except XDRError as exc:
            log.warning("garbage arguments to program %#x procedure %d: %s", prog, proc, exc)
            return head.u32(GARBAGE_ARGS).encoded()
        if self.before_reply is not None and not self.before_reply(connection, prog, proc):
            return None
        return head.u32(SUCCESS).encoded() + results


def portmapper(ports: Callable[[], dict[tuple[int, int], int]]) -> Program:
    """Portmapper v2: NULL and GETPORT(prog, vers, prot, port) -> the TCP port `ports()` names, else 0."""

    def null(args: Unpacker, connection: Connection) -> bytes:
        return b""

    def getport(args: Unpacker, connection: Connection) -> bytes:
        prog, vers, prot = args.u32(), args.u32(), args.u32()
        args.u32()
        port = ports().get((prog, vers), 0) if prot == IPPROTO_TCP else 0
        return Packer().u32(port).encoded()

    return Program(PMAP_PROG, PMAP_VERS, {PMAPPROC_NULL: null, PMAPPROC_GETPORT: getport})


def _read_record(sock: socket.socket) -> bytes | None:
    """One RPC record (all its fragments), or None when the peer closed the connection."""
    record = bytearray()
    while True:
        header = _read_exactly(sock, 4)
        if header is None:
            return None
        (mark,) = struct.unpack(">I", header)
        size = mark & 0x7FFFFFFF
        if len(record) + size > MAX_RECORD_BYTES:
            raise XDRError(f"an RPC record longer than {MAX_RECORD_BYTES} bytes")
        fragment = _read_exactly(sock, size)
        if fragment is None:
            return None
        record += fragment
        if mark & 0x80000000:
            return bytes(record)


def _read_exactly(sock: socket.socket, count: int) -> bytes | None:
    data = bytearray()
    while len(data) < count:
        chunk = sock.recv(count - len(data))
        if not chunk:
            return None
        data += chunk
    return bytes(data)


def _shutdown(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    try:
        sock.close()
    except OSError:
        pass
