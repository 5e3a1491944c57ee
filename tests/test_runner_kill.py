"""SIGKILL of a real `labrig run-sweep` process, between steps and mid-step: `labrig resume` completes the session
with no step lost or duplicated (the killed process cannot switch anything off; its emulator dies with it)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from labrig.session.store import Session
from runner_helpers import assert_complete_and_consistent

PLAN_ARGS = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "2", "--settle", "0.3s",
             "--record", "0.4s", "--realtime"]


def _labrig(*args: str) -> list[str]:
    return [sys.executable, "-c", "from labrig.cli.main import main; main()", *args]


def _journal_lines(sessions: Path) -> int:
    journals = list(sessions.glob("*/steps.jsonl"))
    if not journals:
        return 0
    return sum(1 for line in journals[0].read_text().splitlines() if line.strip())


def _kill_when(sessions: Path, lines: int, extra_delay_s: float) -> None:
    proc = subprocess.Popen(_labrig("run-sweep", "--robot", "60deg", "--bench", "sim", "--sessions-dir",
                                    str(sessions), *PLAN_ARGS),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while _journal_lines(sessions) < lines:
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
    done = subprocess.run(_labrig("resume", str(folder)), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{recorded} of 6 steps already recorded" in done.stdout
    assert_complete_and_consistent(session)
