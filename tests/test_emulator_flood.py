"""Issue 28 item 6: the 33220A emulator under a connection flood keeps answering a real client, with a bounded
number of threads (before: one thread per connection, 2,992 of them, and a new client's *IDN? unanswered)."""

from __future__ import annotations

import resource
import socket
import threading
import time

import pytest

from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import MAX_CLIENTS, SCPIServer

IDLE_CONNECTIONS = 1500


def _descriptors_for(count: int) -> int:
    """Raise this process's soft RLIMIT_NOFILE towards the hard limit so `count` client sockets fit; returns how
    many idle connections the limit allows (the test says so when that is fewer than asked)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    wanted = count + MAX_CLIENTS + 200
    if soft < wanted:
        target = wanted if hard == resource.RLIM_INFINITY else min(hard, wanted)
        resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
        soft = target
    return min(count, soft - MAX_CLIENTS - 200)


def _idn(server: SCPIServer, timeout_s: float = 10) -> str:
    with socket.create_connection(("127.0.0.1", server.port), timeout=timeout_s) as client:
        client.sendall(b"*IDN?\n")
        reply = b""
        while not reply.endswith(b"\n"):
            chunk = client.recv(4096)
            if not chunk:
                break
            reply += chunk
    return reply.decode("latin-1").strip()


def test_a_new_client_is_answered_after_1500_idle_connections():
    count = _descriptors_for(IDLE_CONNECTIONS)
    if count < IDLE_CONNECTIONS:
        pytest.skip(f"RLIMIT_NOFILE allows only {count} idle connections here (hard limit too low)")
    threads_before = threading.active_count()
    peak = [0]
    sampling = threading.Event()

    def sample() -> None:  # the process's threads during the flood, every 10 ms
        while not sampling.wait(0.01):
            peak[0] = max(peak[0], threading.active_count() - threads_before)

    sampler = threading.Thread(target=sample, daemon=True)
    with SCPIServer(Emulator33220A()) as server:
        idle = []
        sampler.start()
        try:
            for _ in range(count):
                idle.append(socket.create_connection(("127.0.0.1", server.port), timeout=10))
            deadline = time.monotonic() + 30
            while (server.connections_accepted < count or server.thread_count > MAX_CLIENTS + 1) \
                    and time.monotonic() < deadline:
                time.sleep(0.05)
            sampling.set()
            print(f"{count} idle connections: at most {peak[0]} threads at once (cap {MAX_CLIENTS}), "
                  f"{server.thread_count} once settled")
            assert server.connections_accepted >= count
            assert server.thread_count <= MAX_CLIENTS + 1  # the accept loop and one thread per served client
            assert peak[0] <= 2 * MAX_CLIENTS  # pushed-out threads take a moment to end; never one per connection
            started = time.monotonic()
            assert _idn(server).startswith("Agilent Technologies,33220A")
            assert time.monotonic() - started < 5
            assert server.connections_pushed_out >= count - MAX_CLIENTS
        finally:
            for sock in idle:
                sock.close()


def test_an_idle_connection_is_closed_and_the_controller_is_pushed_out_last():
    with SCPIServer(Emulator33220A(), max_clients=2, idle_timeout_s=0.5) as server:
        controller = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        controller.sendall(b"*IDN?\n")
        assert controller.recv(4096).startswith(b"Agilent")
        flood = [socket.create_connection(("127.0.0.1", server.port), timeout=5) for _ in range(3)]
        time.sleep(0.2)
        controller.sendall(b"*IDN?\n")
        assert controller.recv(4096).startswith(b"Agilent")  # the flood pushed out each other, not it
        time.sleep(1.0)
        controller.settimeout(5)
        assert controller.recv(1) == b""  # quiet for longer than idle_timeout_s: closed by the server
        for sock in (controller, *flood):
            sock.close()
