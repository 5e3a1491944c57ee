"""Issue 9 with a generator in another process, as a LAN unit is: an unresponsive generator is given up on within
the budget with the loud front-panel line, and two labrig processes cannot drive one generator."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from bench_files import loopback_bench
from runner_helpers import GeneratorProcess, labrig_cmd, wait_until

from labrig.rig import FRONT_PANEL
from labrig.session.store import Session

PLAN = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


class Watched:
    """A `labrig` process whose stderr is collected as it comes (the folder camera asks for each recording there)."""

    def __init__(self, args: list[str], env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(labrig_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env, start_new_session=True)
        self.err: list[str] = []
        self.err_at: list[float] = []
        self.out = ""
        threading.Thread(target=self._collect, daemon=True).start()

    def _collect(self) -> None:
        for line in iter(self.proc.stderr.readline, ""):
            self.err.append(line)
            self.err_at.append(time.monotonic())

    def asked_to_record(self) -> bool:
        return any("record" in line.lower() for line in self.err)

    def finish(self, timeout: float) -> int:
        self.out = self.proc.stdout.read() if self.proc.wait(timeout) is not None else ""
        return self.proc.returncode


@pytest.fixture
def rig(tmp_path, monkeypatch):
    generator = GeneratorProcess(tmp_path)
    watch = tmp_path / "watch"
    watch.mkdir()
    bench = loopback_bench(tmp_path / "bench.toml", generator.resource, watch, timeout_s=0.4)
    import os

    env = dict(os.environ, LABRIG_LOCK_DIR=str(tmp_path / "locks"))
    yield generator, bench, env
    generator.stop()


def _sweep(tmp_path: Path, bench: Path, env: dict[str, str]) -> Watched:
    return Watched(["run-sweep", "--robot", "60deg", "--bench", str(bench), "--sessions-dir", str(tmp_path / "s"),
                    "--yes", *PLAN], env)


def _driving(tmp_path: Path, rig, what: str) -> Watched:
    """A sweep started on the rig and waited for until its first recording runs with the output on."""
    generator, bench, env = rig
    sweep = _sweep(tmp_path, bench, env)
    wait_until(sweep.asked_to_record, 120, what, sweep.proc)
    assert generator.output_on()
    return sweep


@pytest.mark.slow
def test_ctrl_c_with_an_unresponsive_generator_gives_up_in_time_and_says_so(tmp_path, rig):
    generator = rig[0]
    sweep = _driving(tmp_path, rig, "the folder camera's request")
    generator.freeze()  # the generator stops answering with its output on
    started = time.monotonic()
    sweep.proc.send_signal(signal.SIGINT)
    code = sweep.finish(60)
    exited = time.monotonic() - started
    assert code == 130
    time.sleep(0.2)
    assert "output switched off" not in sweep.out and "OFF confirmed" not in sweep.out
    assert sweep.err[-1].strip() == FRONT_PANEL
    told = sweep.err_at[-1] - started
    assert told <= 10.0, told  # given up within the budget, then told at once
    assert exited < 20.0, exited
    session = Session.open(next((tmp_path / "s").iterdir()))
    assert session.manifest.status == "interrupted" and FRONT_PANEL in session.manifest.status_detail
    assert "Traceback" not in "".join(sweep.err)


@pytest.mark.slow
def test_two_processes_cannot_drive_one_generator(tmp_path, rig):
    _, bench, env = rig
    first = _driving(tmp_path, rig, "the first sweep to switch on")
    second = subprocess.run(labrig_cmd("bench", "check", "--bench", str(bench)), capture_output=True, text=True,
                            env=env, timeout=60)
    assert second.returncode == 2
    assert "in use by another labrig process" in second.stderr and "Traceback" not in second.stderr
    # the emergency switch is never locked out
    safe = subprocess.run(labrig_cmd("safe", "--bench", str(bench)), capture_output=True, text=True, env=env,
                          timeout=60)
    assert safe.returncode == 0 and "OFF (confirmed)" in safe.stdout
    first.proc.send_signal(signal.SIGINT)
    assert first.finish(60) in (2, 130)  # interrupted, or failed already: its output was switched off under it
    assert Session.open(next((tmp_path / "s").iterdir())).manifest.status in ("interrupted", "failed")
    third = subprocess.run(labrig_cmd("bench", "check", "--bench", str(bench)), capture_output=True, text=True,
                           env=env, timeout=60)
    assert third.returncode == 0, third.stderr  # the lock went with its process
