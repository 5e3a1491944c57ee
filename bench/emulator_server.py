"""How the emulator server's buffering scales with message length (issue 14/18: it used to be quadratic).

Usage: python bench/emulator_server.py [--repeats 5]

Sends `DATA VOLATILE` messages of 4 096 and 65 536 points (16× longer) in 1 000-byte packets to a loopback
`SCPIServer`, and prints the median time per message of each over `--repeats` runs (± is the standard
deviation between repeats), and the ratio long/short. Linear buffering gives a ratio near 16; the old
`buffer += chunk; split` loop grew with the square of the length. The benchmark fails (prints FAIL) if
the ratio exceeds 40. As a baseline in the same run it also times the framing alone, in process, for the
old loop (bytes concatenation, `b"\n" in buffer` from the start each packet) and the server's
`_message_end` scan, on the 65 536-point message. Figures from a shared, loaded machine vary by tens of
percent.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import time

from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import SCPIServer, _message_end

PACKET = 1000


def _send(server: SCPIServer, points: int) -> float:
    line = b"DATA VOLATILE" + b", 0.5" * points + b"\n"
    with socket.create_connection((server.host, server.port), timeout=60) as sock:
        started = time.perf_counter()
        for start in range(0, len(line), PACKET):
            sock.sendall(line[start:start + PACKET])
        sock.sendall(b"DATA:ATTR:POIN? VOLATILE\n")
        reply = b""
        while not reply.endswith(b"\n"):
            reply += sock.recv(4096)
        elapsed = time.perf_counter() - started
    if reply.strip() != f"+{points}".encode():
        raise SystemExit(f"FAIL: the emulator answered {reply!r} for {points} points")
    return elapsed


def _old_framing(packets: list[bytes]) -> int:
    """The pre-fix loop: immutable bytes grown per packet, searched from the start every time."""
    buffer, lines = b"", 0
    for chunk in packets:
        buffer += chunk
        while b"\n" in buffer:
            _, buffer = buffer.split(b"\n", 1)
            lines += 1
    return lines


def _new_framing(packets: list[bytes]) -> int:
    buffer, scanned, lines = bytearray(), 0, 0
    for chunk in packets:
        buffer += chunk
        while True:
            end, resume = _message_end(buffer, scanned)
            if end < 0:
                break
            del buffer[:end + 1]
            scanned, lines = 0, lines + 1
        scanned = resume
    return lines


def _framing_baseline(repeats: int) -> None:
    line = b"DATA VOLATILE" + b", 0.5" * 65_536 + b"\n"
    packets = [line[start:start + PACKET] for start in range(0, len(line), PACKET)]
    for name, frame in (("old framing", _old_framing), ("new framing", _new_framing)):
        times = []
        for _ in range(repeats):
            started = time.perf_counter()
            assert frame(packets) == 1
            times.append(time.perf_counter() - started)
        spread = statistics.stdev(times) if len(times) > 1 else 0.0
        print(f"{name:>14}: {statistics.median(times) * 1e3:8.1f} ms ± {spread * 1e3:.1f} ms per 65 536-point message")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with SCPIServer(Emulator33220A(command_delay_s=0.0)) as server:
        short = [_send(server, 4_096) for _ in range(args.repeats)]
        long = [_send(server, 65_536) for _ in range(args.repeats)]
    for name, times in (("4 096 points", short), ("65 536 points", long)):
        spread = statistics.stdev(times) if len(times) > 1 else 0.0
        print(f"{name:>14}: {statistics.median(times) * 1e3:8.1f} ms ± {spread * 1e3:.1f} ms (std between repeats)")
    _framing_baseline(args.repeats)
    ratio = statistics.median(long) / statistics.median(short)
    print(f"ratio long/short: {ratio:.1f} for 16× the data (linear: ~16) {'OK' if ratio <= 40 else 'FAIL'}")


if __name__ == "__main__":
    main()
