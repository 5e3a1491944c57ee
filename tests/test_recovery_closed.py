"""Issue 30 item 1: one journal grammar for every reader, so the documented recovery path is closed. One video of
a complete sim session is damaged (deleted, bytes flipped, truncated, header overwritten); then resume --yes,
sessions check, check --repair and analyze each succeed, in that order and again, and every step is measured."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from labrig.cli.main import run
from labrig.session import journal
from labrig.session.store import Session

SHORT = ["--start", "30k", "--stop", "45k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One complete 4-step sim session, recorded once; each test damages a copy."""
    sessions = tmp_path_factory.mktemp("closed") / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    return next(sessions.iterdir())


def _damage(video: Path, how: str) -> None:
    data = bytearray(video.read_bytes())
    if how == "delete":
        video.unlink()
        return
    if how == "flip":
        for at in range(len(data) // 2, len(data) // 2 + 64):
            data[at] ^= 0xFF
    elif how == "truncate":
        del data[len(data) // 2:]
    elif how == "header":
        data[:16] = b"\0" * 16
    video.write_bytes(bytes(data))


@pytest.mark.parametrize("how", ["delete", "flip", "truncate", "header"])
def test_resume_check_repair_analyze_leave_the_latest_good_attempt_in_force(recorded, tmp_path, capsys, how):
    folder = tmp_path / "sessions" / recorded.name
    shutil.copytree(recorded, folder)
    victim = Session(folder).steps()[1]
    _damage(folder / victim.video, how)

    assert run(["resume", str(folder), "--yes"]) == 0
    assert run(["sessions", "check", str(folder)]) == 0, capsys.readouterr()
    assert run(["sessions", "check", str(folder), "--repair"]) == 0
    assert not (folder / "steps.quarantine.jsonl").exists()  # resume's own void line is not damage
    capsys.readouterr()
    assert run(["analyze", str(folder), "--name", "after", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"4 of 4 steps\s+measured", out), out
    assert run(["sessions", "check", str(folder)]) == 0

    session = Session(folder)
    records = {r.step_id: r for r in session.steps()}
    assert records[victim.step_id].attempt == 2  # the new attempt is in force, the damaged one voided
    parsed = journal.parse(session.journal_path.read_text())
    assert not parsed.bad and (victim.step_id, 1) in parsed.voided
    # and a second round changes nothing
    assert run(["sessions", "check", str(folder), "--repair"]) == 0
    assert run(["resume", str(folder), "--yes"]) == 2  # complete: nothing to resume
    assert {r.step_id: r.attempt for r in Session(folder).steps()} == {k: r.attempt for k, r in records.items()}


def test_a_later_record_wins_even_without_its_void_line(tmp_path):
    """The latest unvoided attempt is in force: losing a void line (old repairs quarantined them) cannot bring an
    older attempt back."""
    lines = []
    for attempt in (1, 2):
        lines.append(json.dumps({"step_id": "r01_0030000Hz", "run": 1, "index": 0, "freq_hz": 30000.0, "volts": 80.0,
                                 "attempt": attempt, "generator_vpp": 8.0, "readback_freq_hz": 30000.0,
                                 "readback_vpp": 8.0, "readback_load_ohm": 1e6,
                                 "output_on_utc": "2026-01-01T00:00:00Z", "output_off_utc": "2026-01-01T00:00:01Z",
                                 "drive_on_s": 0.7, "output_off_confirmed": True,
                                 "video": f"videos/r01_0030000Hz.a{attempt}.avi", "video_sha256": "0" * 64,
                                 "video_format": "avi", "frames": 30, "fps": 60.0}))
    parsed = journal.parse("\n".join(lines) + "\n")
    assert not parsed.bad, parsed.bad
    assert parsed.in_force()["r01_0030000Hz"].attempt == 2
    parsed = journal.parse("\n".join([lines[0], lines[1], journal.void_text("r01_0030000Hz", 2, "x", "t")]))
    assert parsed.in_force()["r01_0030000Hz"].attempt == 1
    assert journal.parse('{"void": "r01_0030000Hz", "attempt": "two"}').bad
