"""Shared pieces of the USBTMC and VXI-11 tests: a short sim sweep over a chosen link, a private network
namespace (so a portmapper can own TCP port 111 without root-wide side effects or clashes between xdist
workers), and a bench file for a resource."""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import socket
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pandas as pd
import pytest

from labrig.bench_file import load_bench
from labrig.plan import SweepPlan
from labrig.rig import Rig
from labrig.robot import load_robot
from labrig.sweep import create_session, predictions_table, run_session, tracking_options

T = TypeVar("T")
CLONE_NEWNET = 0x40000000
SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1
ONE_STEP = SweepPlan(start_hz=30e3, stop_hz=35e3, step_hz=5e3, repeats=1, settle_s=0.05, record_s=0.3)


def sim_sweep_over(link: str, tmp_path: Path) -> tuple[Rig, pd.DataFrame]:
    """Run a two-step sweep on the sim bench whose generator is reached over `link`; returns the closed rig
    (its world's emulator can be inspected) and speeds.csv."""
    config = load_bench("sim")
    assert config.sim is not None
    config = config.model_copy(update={"sim": config.sim.model_copy(update={"link": link})})
    profile = load_robot("60deg")
    session = create_session(tmp_path / "sessions", "60deg", profile, config, ONE_STEP, tracking_options(config))
    session.write_predictions(predictions_table(profile, ONE_STEP))
    rig = Rig(config)
    run_session(session, bench=rig, command="test")
    assert session.manifest.status == "complete"
    return rig, pd.read_csv(session.path / "speeds.csv")


def _loopback_up() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        request = struct.pack("16sH14s", b"lo", 0, b"")
        flags = struct.unpack("16sH14s", fcntl.ioctl(sock, SIOCGIFFLAGS, request))[1]
        fcntl.ioctl(sock, SIOCSIFFLAGS, struct.pack("16sH14s", b"lo", flags | IFF_UP, b""))


def in_private_network(body: Callable[[], T]) -> T:
    """Run `body` in a thread of its own network namespace (Linux: namespaces are per thread; threads it
    starts inherit it), with only loopback, up.  Skips the test where unshare is not permitted."""
    libc = ctypes.CDLL(None, use_errno=True)
    outcome: dict[str, object] = {}

    def run() -> None:
        if libc.unshare(CLONE_NEWNET) != 0:
            outcome["skip"] = os.strerror(ctypes.get_errno())
            return
        try:
            _loopback_up()
            outcome["value"] = body()
        except BaseException as exc:  # handed to the test's thread
            outcome["error"] = exc

    thread = threading.Thread(target=run, name="private-netns")
    thread.start()
    thread.join()
    if "skip" in outcome:
        pytest.skip(f"cannot make a network namespace here ({outcome['skip']}; needs root or CAP_SYS_ADMIN)")
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["value"]  # type: ignore[return-value]


def port_is_free(port: int) -> bool:
    with socket.socket() as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as exc:
            return exc.errno != errno.EADDRINUSE
    return True
