"""Issue 30 item 2: every catchable signal whose default would end labrig (SIGUSR1, SIGUSR2, SIGALRM, SIGXCPU, ...)
is handled like SIGTERM by a real `labrig run-sweep`: OUTP OFF read back, the session `interrupted`, the closing
line, exit status 130, no orphaned worker. SIGPIPE stays ignored (Python's default): it cannot end the sweep."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest
from runner_helpers import alive, children_of, labrig_cmd, wait_until

from labrig.safety.signals import CAUGHT
from labrig.session.store import Session

PLAN = ["--start", "30k", "--stop", "45k", "--step", "3k", "--repeats", "1", "--settle", "0.3s", "--record", "0.5s",
        "--realtime"]


def _output_on_sent(sessions: Path) -> bool:
    logs = list(sessions.glob("*/protocol.log"))
    return bool(logs) and ">> OUTP ON" in logs[0].read_text()


def test_every_default_terminate_signal_is_caught():
    for name in ("SIGUSR1", "SIGUSR2", "SIGALRM", "SIGVTALRM", "SIGPROF", "SIGXCPU", "SIGXFSZ", "SIGPOLL",
                 "SIGTERM", "SIGINT", "SIGHUP", "SIGQUIT"):
        assert getattr(signal, name) in CAUGHT, name
    for name in ("SIGKILL", "SIGSTOP", "SIGCHLD", "SIGSEGV", "SIGPIPE"):  # SIGPIPE: ignored (Python's default)
        assert getattr(signal, name) not in CAUGHT, name


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGUSR1, signal.SIGUSR2, signal.SIGALRM, signal.SIGXCPU],
                         ids=lambda s: signal.Signals(s).name)
def test_a_signal_after_the_first_output_on_ends_off_confirmed(tmp_path, signum):
    sessions = tmp_path / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *PLAN),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        wait_until(lambda: _output_on_sent(sessions), 120, "the first OUTP ON", proc)
        children = children_of(proc.pid)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    text = out.decode() + err.decode()
    assert proc.returncode == 130, text[-2000:]  # as SIGTERM's path
    assert "Traceback" not in text and "labrig resume" in text
    assert out.decode().rstrip().splitlines()[-1] == "generator output OFF confirmed"
    session = Session.open(next(sessions.iterdir()))
    assert session.manifest.status == "interrupted"
    assert session.manifest.status_detail.startswith(signal.Signals(signum).name)
    log = (session.path / "protocol.log").read_text().splitlines()
    switches = [line for line in log if line.rstrip().endswith((">> OUTP ON", ">> OUTP OFF"))]
    assert switches[-1].endswith(">> OUTP OFF")
    wait_until(lambda: not [pid for pid in children if alive(pid)], 15, "the worker to end")


@pytest.mark.slow
def test_sigpipe_cannot_end_the_sweep(tmp_path):
    sessions = tmp_path / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *PLAN),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        wait_until(lambda: _output_on_sent(sessions), 120, "the first OUTP ON", proc)
        proc.send_signal(signal.SIGPIPE)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, (out + err).decode()[-2000:]
    assert Session.open(next(sessions.iterdir())).manifest.status == "complete"
