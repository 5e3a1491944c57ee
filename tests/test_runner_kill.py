"""SIGKILL of a real `labrig run-sweep` process, between steps and mid-step: `labrig resume` completes the session
with no step lost or duplicated (the killed process cannot switch anything off; its emulator dies with it)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from runner_helpers import assert_complete_and_consistent, journal_lines, labrig_cmd

from labrig.session.store import Session

PLAN_ARGS = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "2", "--settle", "0.3s",
             "--record", "0.4s", "--realtime"]


def _kill_when(sessions: Path, lines: int, extra_delay_s: float) -> None:
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", "sim", "--sessions-dir",
                                    str(sessions), *PLAN_ARGS),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while journal_lines(sessions) < lines:
            if proc.poll() is not None:
                pytest.fail(f"run-sweep ended before it was killed: {proc.stderr.read().decode()[-2000:]}")
            if time.monotonic() > deadline:
                pytest.fail("run-sweep made no progress")
            time.sleep(0.02)
        time.sleep(extra_delay_s)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()


@pytest.mark.slow
@pytest.mark.parametrize(("lines", "delay"), [(2, 0.0), (3, 0.45)], ids=["between-steps", "mid-step"])
def test_sigkill_then_resume(tmp_path, lines, delay):
    sessions = tmp_path / "sessions"
    _kill_when(sessions, lines, delay)
    folder = next(sessions.iterdir())
    session = Session.open(folder)
    assert session.manifest.status == "running"  # the killed process could not say anything else
    recorded = len(session.steps())
    assert lines <= recorded < 6
    done = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{recorded} of 6 steps already recorded" in done.stdout
    assert_complete_and_consistent(session)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_signal_to_the_cli_switches_off_and_marks_interrupted(tmp_path, signum):
    """A real `labrig run-sweep` process, signalled mid-step: it exits 130, the session says interrupted, and
    its protocol log ends with OUTP OFF read back as 0 (the emulator dies with the process, the log stays)."""
    sessions = tmp_path / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", "sim", "--sessions-dir",
                                    str(sessions), *PLAN_ARGS), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while journal_lines(sessions) < 1:
        assert proc.poll() is None and time.monotonic() < deadline, "run-sweep ended or stalled before the signal"
        time.sleep(0.02)
    time.sleep(0.5)  # into the next step's settle or record, with the output on
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()[-2000:]
    assert b"labrig resume" in out and b"Traceback" not in err
    session = Session.open(next(sessions.iterdir()))
    assert session.manifest.status == "interrupted"
    sent = [line.split(">> ", 1)[1] for line in (session.path / "protocol.log").read_text().splitlines()
            if ">> OUTP" in line and "LOAD" not in line]
    last_switch = [cmd for cmd in sent if cmd in ("OUTP ON", "OUTP OFF")][-1]
    assert last_switch == "OUTP OFF" and sent[-1] == "OUTP?"
    log = (session.path / "protocol.log").read_text()
    assert log.rstrip().splitlines()[-1].endswith("<< 0") or "<< 0" in log.rsplit("OUTP OFF", 1)[1]
