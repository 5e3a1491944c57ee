"""Helpers for the live-view tests: a finished sim session, HTTP calls, strict JSON and a server-sent-event reader."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from bench_files import loopback_bench
from runner_helpers import GeneratorProcess, new_session, run

from labrig.drivers.sim.scene import SceneStyle
from labrig.drivers.sim.synthvideo import steady_poses, write_synthetic_video
from labrig.plan import SweepPlan

TINY_PLAN = SweepPlan(start_hz=33e3, stop_hz=35e3, step_hz=1e3, repeats=1, settle_s=0.2, record_s=0.4)


def finished_sim_session(tmp_path: Path):
    """A short sweep run to the end on the sim bench (virtual clock): real videos, tracks and predictions."""
    session = new_session(tmp_path, TINY_PLAN)
    run(session)
    return session


def strict_json(text: str) -> Any:
    """Parse as a browser would: NaN/Infinity are errors."""
    def reject(constant: str) -> None:
        pytest.fail(f"the JSON contains {constant}, which a browser's JSON.parse rejects")
    return json.loads(text, parse_constant=reject)


def get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as reply:
            return reply.status, reply.read(), reply.headers.get("content-type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers.get("content-type", "")


def post(url: str, body: dict[str, Any], token: str | None = None) -> tuple[int, Any]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Labrig-Token"] = token
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, strict_json(reply.read().decode())
    except urllib.error.HTTPError as exc:
        return exc.code, strict_json(exc.read().decode())


class EventReader:
    """Reads `event: state` messages from /api/events, one at a time."""

    def __init__(self, url: str) -> None:
        self._reply = urllib.request.urlopen(url, timeout=10)

    def next_state(self) -> dict[str, Any]:
        event, data = None, []
        while True:
            line = self._reply.readline().decode().rstrip("\r\n")
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                data.append(line.split(":", 1)[1].strip())
            elif not line and data:
                if event == "state":
                    return strict_json("\n".join(data))
                event, data = None, []

    def close(self) -> None:
        self._reply.close()


# ---- the real-bench path in another process: a 33220A emulator on loopback and a folder camera ----------------
REAL_PLAN = ["--start", "20k", "--stop", "30k", "--step", "10k", "--repeats", "1", "--settle", "0.05s",
             "--record", "0.5s"]


class VendorSoftware:
    """Stands in for the camera vendor's software beside a `labrig` process on a bench with a folder camera: each
    time the process's output asks for a recording, a video of a dot walking at 5 mm/s is saved into the folder."""

    def __init__(self, out: Path, watch: Path) -> None:
        self.out, self.watch = out, watch
        self.saved = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.wait(0.1):
            asked = self.out.read_text(errors="replace").count("start recording now:") if self.out.exists() else 0
            while self.saved < asked:
                self.saved += 1
                self._save(self.saved)

    def _save(self, n: int) -> None:
        poses = steady_poses(30, 60.0, 5.0, start_px=(200.0, 180.0))
        with tempfile.TemporaryDirectory() as scratch:
            path = write_synthetic_video(Path(scratch) / "take.avi", poses, 60.0,
                                         SceneStyle(width=640, height=360, noise_sigma=3.0))
            os.replace(path, self.watch / f"take{n:03d}.avi")

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


class RealBench:
    """A non-sim bench for `labrig` subprocesses: the generator emulator in its own process (reached through
    pyvisa-py like a LAN unit), a folder camera fed by `VendorSoftware`, and a private generator-lock folder."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.generator = GeneratorProcess(tmp_path)
        self.watch = tmp_path / "vendor-export"
        self.watch.mkdir()
        self.bench = loopback_bench(tmp_path / "bench.toml", self.generator.resource, self.watch, timeout_s=0.5,
                                    width=640, height=360)
        self.env = dict(os.environ, LABRIG_LOCK_DIR=str(tmp_path / "locks"))
        self.vendors: list[VendorSoftware] = []

    def start(self, *args: str, out: Path, stdin: int | None = subprocess.DEVNULL) -> subprocess.Popen:
        """`labrig ARGS` on this bench (stdout and stderr into `out`), with vendor software answering it."""
        self.vendors.append(VendorSoftware(out, self.watch))
        return subprocess.Popen([str(Path(sys.executable).with_name("labrig")), *args], cwd=self.tmp_path,
                                stdin=stdin, stdout=out.open("w"), stderr=subprocess.STDOUT, env=self.env, text=True)

    def close(self) -> None:
        for vendor in self.vendors:
            vendor.stop()
        self.generator.stop()


def wait_for_live_url(out: Path, process: subprocess.Popen, timeout_s: float = 240) -> tuple[str, str]:
    """The page's URL and control token, as `--live` prints them."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = re.search(r"live view: (http://\S+/)\s+control token: (\S+)", out.read_text())
        if found:
            return found[1], found[2]
        if process.poll() is not None:
            pytest.fail(f"labrig --live ended early ({process.returncode}): {out.read_text()[-800:]}")
        time.sleep(0.2)
    pytest.fail(f"labrig --live printed no URL within {timeout_s} s: {out.read_text()[-800:]}")


def open_prompt(url: str, timeout_s: float = 120) -> dict[str, Any]:
    """The prompt the page's state shows, once there is one."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        prompt = strict_json(get(url + "api/state")[1].decode())["prompt"]
        if prompt:
            return prompt
        time.sleep(0.2)
    pytest.fail(f"no prompt on {url} within {timeout_s} s")
