"""Issue 28 item 2: the live server's limits, tried as an attacker on the network or in a browser tab would.

The token is checked before the body is read (a 1.5 GB POST leaves the RSS where it was), bodies are capped
(413), connections and event streams are capped (503), idle connections are closed, a foreign Host or Origin is
refused, and a sweep under `--live` completes while 1,100 connections flood its page."""

from __future__ import annotations

import json
import os
import resource
import selectors
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")

from live_helpers import finished_sim_session, get, wait_for_live_url  # noqa: E402

from labrig.live import limits  # noqa: E402
from labrig.live.app import create_app  # noqa: E402
from labrig.live.feed import LiveFeed  # noqa: E402
from labrig.live.folder import SessionFolder  # noqa: E402
from labrig.live.server import CappedH11Protocol, LiveServer, bind  # noqa: E402
from labrig.session.store import Session  # noqa: E402

TOKEN = "the-token"
MB = 1024 * 1024


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Session:
    return finished_sim_session(tmp_path_factory.mktemp("live-limits"))


@pytest.fixture
def control(finished):
    """The in-process (--live) server: feed and token, so control is enabled as when a sweep runs."""
    stops: list[str] = []
    feed = LiveFeed(on_stop=lambda reason="": stops.append(reason))
    app = create_app(SessionFolder(finished.path, with_events=False), feed, TOKEN)
    with LiveServer(app, bind("127.0.0.1", 0)) as server:
        yield server, stops


def _connect(server: LiveServer) -> socket.socket:
    return socket.create_connection((server.host, server.port), timeout=10)


def _status(reply: bytes) -> int:
    return int(reply.split(b" ", 2)[1]) if reply.startswith(b"HTTP/1.1 ") else 0


def _read_reply(sock: socket.socket, timeout_s: float = 10) -> bytes:
    sock.settimeout(timeout_s)
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    except OSError:  # timed out, reset, or closed under us
        pass
    return data


def _stream_body(server: LiveServer, headers: str, total_mb: int) -> tuple[int, int, float]:
    """POST /api/stop with `headers`, then stream up to `total_mb` of body: (status, MB sent, RSS growth MB)."""
    process = psutil.Process()
    before = process.memory_info().rss
    sock = _connect(server)
    sock.sendall(f"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\n{headers}\r\n".encode())
    reply: list[bytes] = []
    reader = threading.Thread(target=lambda: reply.append(_read_reply(sock, 30)), daemon=True)
    reader.start()
    chunk = b"A" * MB
    sent, peak = 0, 0
    sock.settimeout(3)
    try:
        while sent < total_mb:
            sock.sendall(chunk)
            sent += 1
            if sent % 16 == 0:
                peak = max(peak, process.memory_info().rss - before)
    except (OSError, TimeoutError):
        pass  # the server closed the connection, or stopped reading: either way it did not take the body
    time.sleep(0.3)
    peak = max(peak, process.memory_info().rss - before)
    reader.join(10)
    sock.close()
    return _status(reply[0] if reply else b""), sent, peak / MB


def test_a_huge_post_without_the_token_is_refused_with_the_rss_bounded(control):
    server, stops = control
    status, sent, grown = _stream_body(server, "Content-Type: application/json\r\nContent-Length: 1500000000\r\n", 300)
    assert status == 403 and grown < 64 and not stops, (status, sent, grown)


def test_a_huge_post_with_the_token_is_413_and_never_buffered(control):
    server, stops = control
    status, sent, grown = _stream_body(server, f"X-Labrig-Token: {TOKEN}\r\nContent-Length: 1500000000\r\n", 300)
    assert status == 413 and grown < 64 and not stops, (status, sent, grown)
    sock = _connect(server)  # chunked, no length: read at most MAX_BODY_BYTES, then 413
    sock.sendall(f"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Labrig-Token: {TOKEN}\r\n"
                 "Transfer-Encoding: chunked\r\n\r\n".encode() + (b"1000\r\n" + b"A" * 4096 + b"\r\n") * 4)
    assert _status(_read_reply(sock)) == 413 and not stops
    sock.close()


def test_a_foreign_host_or_origin_is_refused(control):
    """DNS rebinding: a page on attacker.example whose name now points at 127.0.0.1 sends its own Host."""
    server, stops = control
    for host, expected in (("attacker.example", 400), (f"attacker.example:{server.port}", 400),
                           (f"127.0.0.1:{server.port}", 200), (f"localhost:{server.port}", 200)):
        sock = _connect(server)
        sock.sendall(f"GET /api/state HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
        assert _status(_read_reply(sock)) == expected, host
        sock.close()
    for origin, expected in (("http://attacker.example", 403), (f"http://127.0.0.1:{server.port}", 200)):
        sock = _connect(server)
        sock.sendall(f"POST /api/stop HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\nOrigin: {origin}\r\n"
                     f"X-Labrig-Token: {TOKEN}\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}".encode())
        assert _status(_read_reply(sock)) == expected, origin
        sock.close()
    assert len(stops) == 1  # only the same-origin request stopped


def test_connections_beyond_the_cap_are_503_and_descriptors_stay_bounded(control):
    server, _ = control
    process = psutil.Process()
    baseline = process.num_fds()
    held = []
    try:
        for _ in range(server.max_connections + 40):
            held.append(_connect(server))
        time.sleep(0.5)
        extra = _connect(server)
        extra.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert _status(_read_reply(extra)) == 503
        extra.close()
        # the test's own client sockets are in this process too: the server's share is what exceeds them
        server_fds = process.num_fds() - baseline - len(held)
        assert server_fds <= server.max_connections + 8, server_fds
    finally:
        for sock in held:
            sock.close()
    time.sleep(0.5)
    assert get(server.url + "api/state")[0] == 200


def test_event_streams_beyond_their_cap_are_503(control):
    server, _ = control
    streams = []
    try:
        for _ in range(limits.stream_cap()):
            sock = _connect(server)
            sock.sendall(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert _status(_read_reply(sock)) == 200
            streams.append(sock)
        sock = _connect(server)
        sock.sendall(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert _status(_read_reply(sock)) == 503
        sock.close()
        assert get(server.url + "api/state")[0] == 200  # state and control still answer
    finally:
        for sock in streams:
            sock.close()


def test_an_idle_connection_is_closed(control, monkeypatch):
    server, _ = control
    monkeypatch.setattr(CappedH11Protocol, "first_request_s", 0.5)
    sock = _connect(server)
    sock.settimeout(10)
    started = time.monotonic()
    assert sock.recv(1) == b"" and time.monotonic() - started < 5  # closed by the server, no request sent
    sock.close()


def test_the_connection_cap_keeps_the_runners_reserve():
    assert limits.connection_cap(256) == (256 - limits.RUNNER_RESERVED_FDS) // 4
    assert limits.connection_cap(1024) == limits.MAX_CONNECTIONS
    assert limits.connection_cap(100) == limits.MIN_CONNECTIONS
    for soft in (64, 256, 1024, 4096):
        assert limits.connection_cap(soft) + limits.RUNNER_RESERVED_FDS <= max(soft, 150)


# ---- the sweep under a flood -----------------------------------------------------------------------------------

FLOOD = 1100
SWEEP_SOFT_LIMIT = 256


def _raise_own_fd_limit(needed: int) -> int:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < needed and (hard == resource.RLIM_INFINITY or hard >= needed):
        resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def _low_fd_limit() -> None:  # in the sweep's process, before exec: `ulimit -n 256`
    resource.setrlimit(resource.RLIMIT_NOFILE, (SWEEP_SOFT_LIMIT, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))


class Flood:
    """`count` connections kept open at once, each asking for the event stream; one the server closes is opened
    again at once (non-blocking connects, so a full listen queue slows the flood but never stops it)."""

    REOPEN_PER_ROUND = 20

    def __init__(self, address: tuple[str, int], count: int) -> None:
        self.address, self.count = address, count
        self.attempts = self.established = self.closed_by_server = 0
        self._selector = selectors.DefaultSelector()
        self._closed: list[None] = []  # connections the server closed, to open again
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        for _ in range(self.count):
            self._open()
        self._thread.start()

    def _open(self) -> None:
        sock = socket.socket()
        sock.setblocking(False)
        sock.connect_ex(self.address)
        self.attempts += 1
        self._selector.register(sock, selectors.EVENT_WRITE, "connecting")

    def _run(self) -> None:
        while not self._stop.is_set():
            for _ in range(min(len(self._closed), self.REOPEN_PER_ROUND)):  # throttled: the flood must not take
                self._open()  # the CPU the sweep needs (the sim bench's virtual clock keeps its timing anyway)
                self._closed.pop()
            for key, _ in self._selector.select(timeout=0.05):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                if key.data == "connecting":
                    if sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR):
                        self._replace(sock)
                        continue
                    try:
                        sock.send(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                    except OSError:
                        self._replace(sock)
                        continue
                    self.established += 1
                    self._selector.modify(sock, selectors.EVENT_READ, "open")
                    continue
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:
                    self.closed_by_server += 1
                    self._replace(sock)

    def _replace(self, sock: socket.socket) -> None:
        self._selector.unregister(sock)
        sock.close()
        self._closed.append(None)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)
        for key in list(self._selector.get_map().values()):
            key.fileobj.close()  # type: ignore[union-attr]
        self._selector.close()


@pytest.mark.slow
def test_a_sweep_completes_under_a_connection_flood(tmp_path: Path):
    """1,100 event-stream connections to the page of a sweep whose process may open 256 files: before the caps
    the sweep died ('too many open files', at its first import or video writer); now it completes, OFF confirmed.
    The sim bench runs on its virtual clock, so the machine's load cannot make a recording 'too long'."""
    own = _raise_own_fd_limit(FLOOD + 200)
    flood = min(FLOOD, own - 100)
    assert flood >= 4 * SWEEP_SOFT_LIMIT, f"this test needs {4 * SWEEP_SOFT_LIMIT + 100} descriptors, has {own}"
    out = tmp_path / "out.txt"
    argv = [str(Path(sys.executable).with_name("labrig")), "run-sweep", "--robot", "60deg", "--bench", "sim",
            "--sessions-dir", str(tmp_path / "sessions"), "--start", "30k", "--stop", "34k", "--step", "1k",
            "--repeats", "1", "--settle", "0.3s", "--record", "0.5s", "--live", "--port", "0"]
    process = subprocess.Popen(argv, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=out.open("w"),
                               stderr=subprocess.STDOUT, preexec_fn=_low_fd_limit,
                               env=dict(os.environ, LABRIG_LOCK_DIR=str(tmp_path / "locks")))
    try:
        url, _ = wait_for_live_url(out, process)
        host, port = url.split("//", 1)[1].rstrip("/").rsplit(":", 1)
        flooder = Flood((host, int(port)), flood)
        flooder.start()
        code = process.wait(timeout=300)
    finally:
        if process.poll() is None:
            process.kill()
    flooder.stop()
    text = out.read_text()
    print(f"flood: {flooder.attempts} connection attempts ({flood} open at once), {flooder.established} "
          f"established, {flooder.closed_by_server} closed by the server")
    assert flooder.attempts >= flood and flooder.established >= 2 * limits.MAX_CONNECTIONS, vars(flooder)
    assert code == 0 and "Too many open files" not in text, text[-2000:]
    session = next((tmp_path / "sessions").iterdir())
    manifest = json.loads((session / "session.json").read_text())
    assert manifest["status"] == "complete" and "OFF confirmed" in text, text[-2000:]
