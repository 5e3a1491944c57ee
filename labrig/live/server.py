"""Serve the live app with uvicorn on a background thread, on a socket bound (and checked) up front.

The server shares its process with the sweep: it holds at most `limits.connection_cap()` connections (more are
answered 503 and closed at once), closes a connection that sends no request, caps header sizes, and answers
only requests whose Host (and, for a POST, Origin) names this machine as the page was opened: a web page on
another site that rebinds its DNS name to 127.0.0.1 is refused (400), and so is its form or script (403).
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import threading
import time

import uvicorn
from starlette.applications import Starlette
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.types import ASGIApp, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol

from labrig.errors import ConfigError
from labrig.live import limits

LOOPBACK = "127.0.0.1"


class LiveServer:
    """uvicorn serving `app` on a socket from `bind` in a daemon thread."""

    def __init__(self, app: Starlette, sock: socket.socket) -> None:
        self.socket = sock
        self.host, self.port = sock.getsockname()[:2]
        self._closing = getattr(app.state, "closing", None)
        self.max_connections = limits.connection_cap()
        hosts = allowed_hosts(self.host)
        guarded: ASGIApp = app if hosts is None else TrustedHostMiddleware(OriginCheck(app, hosts), hosts,
                                                                           www_redirect=False)
        protocol = type("CappedH11Protocol", (CappedH11Protocol,), {"max_connections": self.max_connections})
        config = uvicorn.Config(guarded, log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=2, http=protocol, limit_concurrency=self.max_connections + 1,
                                h11_max_incomplete_event_size=limits.MAX_HEADER_BYTES,
                                timeout_keep_alive=limits.KEEP_ALIVE_S, backlog=limits.ACCEPT_BATCH)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self.socket]},
                                        name="labrig-live", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self, timeout_s: float = 10.0) -> LiveServer:
        logging.getLogger("uvicorn.error").setLevel(logging.WARNING)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise ConfigError(f"the live view could not start on {self.url}", "try another --port")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        if self._closing is not None:
            self._closing.set()
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.socket.close()

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class CappedH11Protocol(H11Protocol):
    """uvicorn's HTTP/1.1 protocol with a hard cap on open connections and a deadline for the first request.

    Past the cap a connection is answered 503 and closed as soon as it is accepted, so a flood costs the
    process one descriptor for a moment, never one each for as long as the flood likes."""

    max_connections = limits.MAX_CONNECTIONS
    first_request_s = limits.FIRST_REQUEST_S
    _refused = False

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        if len(self.connections) >= self.max_connections:
            self._refused = True
            body = b"the live view is serving as many connections as it may; close another page and retry\n"
            transport.write(b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain\r\nconnection: close\r\n"
                            b"retry-after: 5\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n" + body)
            transport.close()
            return
        super().connection_made(transport)
        # closed unless a request starts in time (uvicorn cancels this timer at the first byte received)
        self.timeout_keep_alive_task = self.loop.call_later(self.first_request_s, self.timeout_keep_alive_handler)

    def data_received(self, data: bytes) -> None:
        if not self._refused:
            super().data_received(data)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._refused:
            return
        super().connection_lost(exc)


class OriginCheck:
    """Refuse (403) a request other than GET/HEAD whose Origin header names a host the page is not served as: a
    form or script on another site. Requests without Origin (curl, the tests) pass on to the token check."""

    def __init__(self, app: ASGIApp, hosts: list[str]) -> None:
        self.app = app
        self.hosts = hosts

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] not in ("GET", "HEAD"):
            origin = dict(scope["headers"]).get(b"origin")
            if origin is not None and _origin_host(origin.decode("latin-1")) not in self.hosts:
                from starlette.responses import PlainTextResponse

                await PlainTextResponse("cross-site request refused", status_code=403,
                                        headers={"connection": "close"})(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _origin_host(origin: str) -> str:
    """The host part of an Origin header (`http://127.0.0.1:8765` -> `127.0.0.1`, `[::1]` kept bracketed)."""
    from urllib.parse import urlsplit

    try:
        host = urlsplit(origin).hostname or ""
    except ValueError:
        return ""
    return f"[{host}]" if ":" in host else host.lower()


def allowed_hosts(bound: str) -> list[str] | None:
    """Host names the page answers to: the loopback names, plus the address it listens on and this machine's
    names when that is not loopback. None (any Host) when it listens on every address (0.0.0.0 or ::), where
    the page is open to the network anyway."""
    if bound in ("0.0.0.0", "::"):
        return None
    hosts = ["127.0.0.1", "localhost", "[::1]"]
    if not is_loopback(bound):
        shown = f"[{bound}]" if ":" in bound else bound
        hosts += [shown, socket.gethostname().lower(), socket.getfqdn().lower()]
    return list(dict.fromkeys(hosts))


def bind(host: str = LOOPBACK, port: int = 8765) -> socket.socket:
    """A listening socket on host:port (0 = any free port), or a one-line error naming the port and the fix.

    Bound before anything else starts, so a busy port fails before a session is created."""
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port {port} is not a TCP port", "use a number from 1024 to 65535, or 0 for any free port")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ConfigError(f"cannot serve the live view on {host}:{port} ({exc.strerror})",
                          "pass another --port (or --port 0 for any free one), or check --host") from None
    sock.listen(64)
    return sock


def is_loopback(host: str) -> bool:
    """True for 127.x, ::1 and localhost; anything else exposes the page to the network."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
