"""Issue 9: the disk fills up mid-sweep (a real, small tmpfs): the run ends with OUTP OFF confirmed, the session
is marked even though the disk is full, no truncated video is journaled, and resume completes the session."""

from __future__ import annotations

import subprocess
import time

import pytest
from runner_helpers import assert_complete_and_consistent, journal_lines, labrig_cmd, wait_until

from labrig.integrity import frames_in_file
from labrig.session.store import Session
from labrig.testing import fill_disk

PLAN = ["--start", "30k", "--stop", "45k", "--step", "3k", "--repeats", "1", "--settle", "0.2s", "--record", "0.5s",
        "--realtime"]


@pytest.mark.slow
def test_disk_full_mid_sweep_ends_safe_and_resumes_without_corruption(small_disk):
    sessions = small_disk / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *PLAN),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    wait_until(lambda: journal_lines(sessions) >= 2, 120, "two journaled steps", proc)
    ballast = fill_disk(small_disk)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, out + err
    assert "Traceback" not in err
    assert out.rstrip().splitlines()[-1] == "generator output OFF confirmed"
    folder = next(sessions.iterdir())
    session = Session.open(folder)
    assert session.manifest.status == "failed"  # marked although the disk was full
    for path in ballast:
        path.unlink()
    time.sleep(0.1)
    done = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_complete_and_consistent(session)
    for record in session.steps():  # no silently truncated video counts as measured
        assert frames_in_file(session.path / record.video) == record.frames
