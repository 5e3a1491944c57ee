"""Issue 9 through the CLI, with real signals to a real `labrig run-sweep` process: every catchable termination
(SIGHUP, SIGQUIT, SIGTERM, SIGINT, bursts) ends with OUTP OFF read back, the session `interrupted`, an honest last
line, no traceback and no orphaned worker; SIGKILL leaves no orphans and the session shows its process died."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from runner_helpers import alive, assert_complete_and_consistent, children_of, journal_lines, labrig_cmd, wait_until

from labrig.safety.liveness import PROCESS_DIED, displayed_status, session_process_alive
from labrig.session.store import Session

PLAN = ["--start", "30k", "--stop", "45k", "--step", "3k", "--repeats", "1", "--settle", "0.3s", "--record", "0.5s",
        "--realtime"]


def _start(sessions: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", "sim", "--sessions-dir",
                                       str(sessions), *PLAN, *extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _last_switch_read_back_off(session: Session) -> bool:
    lines = (session.path / "protocol.log").read_text().splitlines()
    sent = [(i, line.split(">> ", 1)[1]) for i, line in enumerate(lines) if ">> OUTP" in line and "LOAD" not in line]
    switches = [(i, cmd) for i, cmd in sent if cmd in ("OUTP ON", "OUTP OFF")]
    last_index, last = switches[-1]
    replies = [line for line in lines[last_index:] if "<< " in line]
    return last == "OUTP OFF" and any(line.endswith("<< 0") for line in replies)


def _wait_running(proc, sessions: Path, lines: int = 1) -> list[int]:
    wait_until(lambda: journal_lines(sessions) >= lines, 120, f"{lines} journaled step(s)", proc)
    time.sleep(0.4)  # into the next step's settle or record, with the output on
    return children_of(proc.pid)


def _assert_no_orphans(children: list[int]) -> None:
    assert children, "the analysis worker was not found"
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in children if alive(pid)], "worker or resource tracker left behind"


@pytest.mark.slow
@pytest.mark.parametrize("burst", [1, 5], ids=["once", "burst-of-5"])
@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGINT],
                         ids=["sighup", "sigquit", "sigterm", "sigint"])
def test_every_catchable_signal_switches_off_and_marks_interrupted(tmp_path, signum, burst):
    if burst > 1 and signum in (signal.SIGHUP, signal.SIGQUIT):
        pytest.skip("bursts are exercised with the operator's keys (Ctrl-C) and with SIGTERM")
    sessions = tmp_path / "sessions"
    proc = _start(sessions)
    children = _wait_running(proc, sessions)
    for _ in range(burst):
        proc.send_signal(signum)
        time.sleep(0.05)
    out, err = proc.communicate(timeout=60)
    text = out.decode() + err.decode()
    # a signal of the burst may land after labrig finished and Python reset its handlers: it then ends the
    # process (-SIGINT) after the final line was printed; every check below still holds
    assert proc.returncode == 130 or (burst > 1 and proc.returncode == -signum), text[-2000:]
    assert "Traceback" not in text and "labrig resume" in text
    assert out.decode().rstrip().splitlines()[-1] == "generator output OFF confirmed"
    session = Session.open(next(sessions.iterdir()))
    assert session.manifest.status == "interrupted"
    assert session.manifest.status_detail.startswith(signal.Signals(signum).name if signum != signal.SIGINT
                                                     else "Ctrl-C")
    assert _last_switch_read_back_off(session)
    _assert_no_orphans(children)


@pytest.mark.slow
def test_under_nohup_a_closed_terminal_does_not_stop_the_sweep(tmp_path):
    sessions = tmp_path / "sessions"
    proc = subprocess.Popen(["nohup", *labrig_cmd("run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions),
                                                  *PLAN)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, cwd=tmp_path)
    _wait_running(proc, sessions)
    proc.send_signal(signal.SIGHUP)
    proc.communicate(timeout=180)
    assert proc.returncode == 0
    assert_complete_and_consistent(Session.open(next(sessions.iterdir())))


@pytest.mark.slow
def test_sigkill_leaves_no_orphans_and_the_session_shows_its_process_died(tmp_path):
    sessions = tmp_path / "sessions"
    proc = _start(sessions)
    children = _wait_running(proc, sessions)
    folder = next(sessions.iterdir())
    assert session_process_alive(folder) and displayed_status(folder, "running") == "running"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    _assert_no_orphans(children)
    session = Session.open(folder)
    assert session.manifest.status == "running"  # the killed process could not say anything else
    assert not session_process_alive(folder)
    assert displayed_status(folder, session.manifest.status) == PROCESS_DIED
    done = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_complete_and_consistent(session)
