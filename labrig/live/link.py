"""Wiring an in-process run to the live view: the page subscribes to the run's event bus and is served on a
socket bound before the sweep starts. Stop cancels through the bus's token, exactly like Ctrl-C."""

from __future__ import annotations

import secrets
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from labrig.errors import ConfigError
from labrig.events import EventBus
from labrig.live.feed import LiveFeed
from labrig.session.store import Session

#: Time left to open pages to fetch the final state before the server goes (the stream polls every 0.25 s).
FINAL_STATE_S = 0.6


def reserve(live: bool, host: str, port: int) -> socket.socket | None:
    """With `--live`, bind the page's socket now (a busy port is an error before any session exists)."""
    if not live:
        return None
    try:
        from labrig.live import app  # noqa: F401 - fails here, before the sweep, if the extra is missing
        from labrig.live.server import bind
    except ImportError as exc:
        raise ConfigError(f"--live needs the live extra ({exc.name} is not installed)",
                          "install it with: pip install 'labrig[live]'") from None
    return bind(host, port)


@contextmanager
def serve_run(session: Session, bus: EventBus, sock: socket.socket | None,
              announce: Callable[[str], None]) -> Iterator[LiveFeed | None]:
    """Serve the live page on `sock` (from `reserve`) while the block runs the sweep on `bus`; no socket, no page."""
    if sock is None:
        yield None
        return
    from labrig.live.app import create_app
    from labrig.live.folder import SessionFolder
    from labrig.live.server import LiveServer, is_loopback

    feed = LiveFeed(on_stop=bus.cancel.cancel)
    token = secrets.token_urlsafe(12)
    server = LiveServer(create_app(SessionFolder(session.path, with_events=False), feed, token), sock)
    bus.subscribe(feed)
    server.start()
    try:
        if not is_loopback(server.host):
            announce(f"[bold yellow]warning[/]: the live view listens on {server.host}: anyone who can reach this "
                     "machine can watch the sweep (Stop and prompts still need the token)")
        announce(f"live view: {server.url}  control token: [bold]{token}[/] (or open {server.url}#token={token})")
        yield feed
    finally:
        bus.flush()
        bus.unsubscribe(feed)
        threading.Event().wait(FINAL_STATE_S)
        server.stop()
