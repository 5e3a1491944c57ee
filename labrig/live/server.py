"""Serve the live app with uvicorn on a background thread, on a socket bound (and checked) up front."""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time

import uvicorn
from starlette.applications import Starlette

from labrig.errors import ConfigError

LOOPBACK = "127.0.0.1"


class LiveServer:
    """uvicorn serving `app` on a socket from `bind` in a daemon thread."""

    def __init__(self, app: Starlette, sock: socket.socket) -> None:
        self.socket = sock
        self.host, self.port = sock.getsockname()[:2]
        self._closing = getattr(app.state, "closing", None)
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                timeout_graceful_shutdown=2)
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
