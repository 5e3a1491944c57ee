"""Issue 30 item 4: `safety.max_drive_on_s` holds when labrig's process is frozen (SIGSTOP) or killed, through the
separate drive-guard process and its own connection; a settle stretched by a freeze is not journaled as good."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from bench_files import loopback_bench
from runner_helpers import GeneratorProcess, alive, children_of, labrig_cmd, wait_until

from labrig.session import journal
from labrig.session.store import Session

PLAN = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]
LIMIT_S = 3.0
#: Time allowed beyond the limit: the guard's OUTP OFF and read-back, the emulator's state file (20 ms), the load.
MARGIN_S = 2.0


@pytest.fixture
def driving(tmp_path):
    """A real-bench sweep (loopback generator, folder camera that waits for its file) with its output on."""
    generator = GeneratorProcess(tmp_path)
    watch = tmp_path / "watch"
    watch.mkdir()
    bench = loopback_bench(tmp_path / "bench.toml", generator.resource, watch, timeout_s=0.4)
    bench.write_text(bench.read_text().replace("max_pzt_volts = 100.0", f"max_pzt_volts = 100.0\nmax_drive_on_s = "
                                               f"{LIMIT_S}").replace("handoff_timeout_s = 20.0",
                                                                     "handoff_timeout_s = 10.0"))
    env = dict(os.environ, LABRIG_LOCK_DIR=str(tmp_path / "locks"))
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--bench", str(bench), "--sessions-dir",
                                       str(tmp_path / "s"), "--yes", *PLAN),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    try:
        wait_until(generator.output_on, 120, "the output to go on", proc)
        yield generator, proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
        proc.communicate(timeout=30)
        generator.stop()


def _reads_off(generator: GeneratorProcess) -> bool:
    """The emulator's state file says off."""
    return not generator.output_on()


def _seconds_until_off(generator: GeneratorProcess, since: float, timeout_s: float) -> float:
    wait_until(lambda: _reads_off(generator), timeout_s, "the output to go off")
    return time.monotonic() - since


@pytest.mark.slow
def test_a_frozen_labrig_cannot_keep_the_output_on_past_the_limit(driving):
    generator, proc = driving
    seen_on = time.monotonic()
    guards = children_of(proc.pid)
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        took = _seconds_until_off(generator, seen_on, LIMIT_S + 30)
        assert took <= LIMIT_S + MARGIN_S, took
        time.sleep(0.5)
        assert _reads_off(generator)  # and it stays off while labrig is still frozen
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err[-2000:]
    assert "max_drive_on_s" in err and "Traceback" not in err
    wait_until(lambda: not [pid for pid in guards if alive(pid)], 15, "labrig's children to end")


@pytest.mark.slow
def test_a_killed_labrig_has_its_output_switched_off_by_the_guard(driving):
    generator, proc = driving
    guards = children_of(proc.pid)
    killed = time.monotonic()
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _seconds_until_off(generator, killed, 30) <= MARGIN_S + 1.0
    wait_until(lambda: not [pid for pid in guards if alive(pid)], 15, "the guard to end")


CHILD = r"""
import sys
from pathlib import Path
import labrig.rig as rig
marker, settle = Path(sys.argv[1]), float(sys.argv[2])
original = rig.Rig.wait
def wait(self, seconds):
    if seconds == settle and not marker.exists():
        marker.write_text("settling")
    return original(self, seconds)
rig.Rig.wait = wait
from labrig.cli.main import main
sys.argv = ["labrig", *sys.argv[3:]]
main()
"""


@pytest.mark.slow
def test_a_settle_stretched_by_sigstop_is_not_journaled_as_good(tmp_path):
    sessions = tmp_path / "sessions"
    marker = tmp_path / "settling"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(marker), "0.3", "run-sweep", "--robot", "60deg",
                             "--sessions-dir", str(sessions), "--start", "30k", "--stop", "40k", "--step", "5k",
                             "--repeats", "1", "--settle", "0.3s", "--record", "0.5s", "--realtime"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_until(marker.exists, 120, "the first settle", proc)
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(3.0)  # the freeze itself: longer than settle + slack (0.3 + 1.0 s)
        os.kill(proc.pid, signal.SIGCONT)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    session = Session.open(next(sessions.iterdir()))
    first = session.manifest.plan.steps()[0].step_id
    records = {r.step_id: r for r in session.steps()}
    assert records[first].attempt == 2, records[first]  # the stretched attempt was set aside and redone
    assert (session.path / "videos" / "damaged").is_dir()
    assert not journal.parse(session.journal_path.read_text()).bad
    assert "settle" in err + out


def test_stretched_steps_are_redone_in_process(tmp_path, monkeypatch):
    """The runner's rule alone: a settle taking far longer than planned (here: the sim bench's wait is made slow
    for the first step only) is set aside and recorded again at once."""
    from runner_helpers import new_session, run

    import labrig.rig as rig

    session = new_session(tmp_path)
    original = rig.Rig.wait
    calls = {"n": 0}

    def slow_first(self, seconds: float) -> None:
        calls["n"] += 1
        if calls["n"] == 1:
            time.sleep(session.manifest.plan.settle_s + 1.5)
        original(self, seconds)

    monkeypatch.setattr(rig.Rig, "wait", slow_first)
    run(session)
    first = session.manifest.plan.steps()[0].step_id
    assert {r.step_id: r.attempt for r in session.steps()}[first] == 2
    assert any(Path(p).name.startswith(f"{first}.a1") for p in (session.path / "videos" / "damaged").iterdir())
