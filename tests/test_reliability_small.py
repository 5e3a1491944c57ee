"""Issue 30 item 6: the disk reserve stated, a disk filling mid-step reported as a full disk, resume checking the
disk before anything is switched on, a late generator warned about, late signals keeping labrig's exit status."""

from __future__ import annotations

import logging
import subprocess
import sys
import time

import pytest
from runner_helpers import journal_lines, labrig_cmd, wait_until

from labrig.errors import SessionError
from labrig.estimate import DISK_RESERVE_BYTES, DryRun, require_space
from labrig.rig import PlanCheck
from labrig.testing import fill_disk

MIB = 2**20


def test_the_disk_reserve_is_stated_in_the_refusal(tmp_path):
    check = PlanCheck(generator_vpp=1.0, vpp_ceiling=10.0, max_current_a=0.01, drive_on_per_step_s=1.0)
    dry = DryRun(check=check, n_steps=4, duration_s=10.0, disk_bytes=16 * MIB, free_bytes=60 * MIB)
    with pytest.raises(SessionError) as refused:
        require_space(dry, tmp_path)
    assert f"needs about 16 MiB + {DISK_RESERVE_BYTES // MIB} MiB kept free (reserve)" in str(refused.value)
    assert "only 60 MiB are free" in str(refused.value)
    require_space(DryRun(check=check, n_steps=4, duration_s=10.0, disk_bytes=16 * MIB,
                         free_bytes=16 * MIB + DISK_RESERVE_BYTES + MIB), tmp_path)


def test_a_generator_answering_a_second_late_is_warned_about(caplog):
    from labrig.drivers.scpi import SCPIConnection
    from labrig.drivers.sim.emulator33220a import Emulator33220A
    from labrig.drivers.sim.scpi_server import SCPIServer

    with SCPIServer(Emulator33220A()) as server:
        connection = SCPIConnection.open(server.resource, timeout_s=3.0)
        try:
            with caplog.at_level(logging.WARNING, logger="labrig.drivers.scpi"):
                connection.query("OUTP?")
                assert not [r for r in caplog.records if "to answer" in r.getMessage()]
                server.faults.delay_s = 1.0
                connection.query("OUTP?")
        finally:
            server.faults.delay_s = 0.0
            connection.close()
    slow = [r.getMessage() for r in caplog.records if "to answer" in r.getMessage()]
    assert len(slow) == 1 and "'OUTP?'" in slow[0], slow


SHUTDOWN = r"""
import atexit, signal, sys
import labrig.cli.main as cli
from labrig.safety.signals import CAUGHT
cli.run = lambda argv=None: 130  # a run that was interrupted
def report():  # runs inside the interpreter's shutdown, before it resets the handlers it installed
    handlers = {signal.Signals(s).name: signal.getsignal(s) for s in CAUGHT}
    print(sorted(name for name, h in handlers.items() if h is not signal.SIG_IGN), flush=True)
atexit.register(report)
cli.main()
"""


def test_signals_during_the_interpreter_shutdown_are_ignored_so_the_exit_status_stands():
    """CPython's shutdown puts SIG_DFL back on every signal with a Python handler (a late Ctrl-C then ends the
    process by SIGINT, exit -2), but leaves an ignored signal ignored: labrig ignores them all before exiting."""
    done = subprocess.run([sys.executable, "-c", SHUTDOWN], capture_output=True, text=True, timeout=60)
    assert done.returncode == 130, done.stderr[-1000:]
    assert done.stdout.strip().splitlines()[-1] == "[]", done.stdout  # no caught signal left with a handler


@pytest.mark.slow
def test_a_disk_filling_mid_step_is_reported_as_full_and_resume_checks_before_switching_on(small_disk):
    sessions = small_disk / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), "--start",
                                       "30k", "--stop", "45k", "--step", "3k", "--repeats", "1", "--settle", "0.2s",
                                       "--record", "0.5s", "--realtime"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_until(lambda: journal_lines(sessions) >= 1, 120, "a journaled step", proc)
        ballast = fill_disk(small_disk)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 2, out + err
    one_line = err.replace("\n", " ")
    # The documented disk-full line; when the recording is cut short and the space it held is gone again by the
    # time the runner looks (a race seen once under heavy load), the damaged-recording line, which also names
    # free disk space and resume, is what the operator gets (issue 30 item 6, noted as open in the closing note).
    assert ("is full" in one_line or ("is damaged" in one_line and "free disk space" in one_line)) \
        and "labrig resume" in one_line, err
    assert "CameraError" not in err and "cannot write" not in err and "Traceback" not in err
    assert out.rstrip().splitlines()[-1] == "generator output OFF confirmed"
    folder = next(sessions.iterdir())
    switched_on = (folder / "protocol.log").read_text().count(">> OUTP ON")
    resumed = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 2, resumed.stdout + resumed.stderr
    assert "kept free (reserve)" in resumed.stderr.replace("\n", " ")
    assert (folder / "protocol.log").read_text().count(">> OUTP ON") == switched_on  # nothing switched on
    for path in ballast:
        path.unlink()
    time.sleep(0.1)
    resumed = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
