"""What the live page's server may take from the process that drives the hardware: connections, streams, bytes.

Under `--live` the server shares its process with the sweep, so its file descriptors come out of the same
`RLIMIT_NOFILE`: the sweep keeps `RUNNER_RESERVED_FDS` for itself (camera, video writer, journal, protocol
log, libraries) and the server gets at most a quarter of the rest. Connections beyond the cap are answered
503 and closed at once; a connection that sends no request within `FIRST_REQUEST_S` is closed.
"""

from __future__ import annotations

import resource

#: File descriptors the sweep keeps for itself, whatever the page's visitors do.
RUNNER_RESERVED_FDS = 128
#: Open connections the server holds at most (fewer when the fd limit is low).
MAX_CONNECTIONS = 64
#: The fewest connections the page works with (one page: state, events, frame, a POST).
MIN_CONNECTIONS = 4
#: Event streams (`/api/events`) open at once; each holds a connection for as long as the page is open.
MAX_STREAMS = 16
#: A request body (Stop, a prompt's answer) is a few dozen bytes of JSON; anything above is refused with 413.
MAX_BODY_BYTES = 4096
#: Request line and headers together (h11's incomplete-event cap).
MAX_HEADER_BYTES = 16 * 1024
#: A connection that sends no request in this time is closed (an idle flood frees its descriptors).
FIRST_REQUEST_S = 10.0
#: Connections asyncio accepts in one go (its `backlog`): each is open until the next turn of the loop, even
#: one refused at once, so a large batch (uvicorn's default is 2,048) would let a flood exhaust the descriptors.
ACCEPT_BATCH = 16
#: Keep-alive between requests.
KEEP_ALIVE_S = 5


def fd_soft_limit() -> int:
    """This process's soft RLIMIT_NOFILE (a large number where there is none)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return soft if soft != resource.RLIM_INFINITY else 1 << 20


def connection_cap(soft_limit: int | None = None) -> int:
    """Connections the server may hold: a quarter of the descriptors left after the sweep's reserve, at most
    `MAX_CONNECTIONS` and at least `MIN_CONNECTIONS`."""
    soft = fd_soft_limit() if soft_limit is None else soft_limit
    return max(MIN_CONNECTIONS, min(MAX_CONNECTIONS, (soft - RUNNER_RESERVED_FDS) // 4))


def stream_cap(connections: int | None = None) -> int:
    """Event streams at once: half the connections (the rest serve state, frames and control), at most 16."""
    return max(1, min(MAX_STREAMS, (connection_cap() if connections is None else connections) // 2))
