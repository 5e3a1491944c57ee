"""`labrig run-sweep`, `resume`, `sessions list|show` and `analyze` through the CLI on the sim bench."""

from __future__ import annotations

import hashlib

import pandas as pd
import pytest

from labrig.cli.main import run

SHORT = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


def _digest(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and "analyses" not in p.parts}


def test_dry_run_checks_and_switches_nothing_on(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--dry-run", "--sessions-dir", str(sessions)]) == 0
    out = capsys.readouterr().out
    assert "91 frequencies" in out and "273 steps" in out and "7.5 Vpp" in out and "nothing was switched on" in out
    assert not sessions.exists()


@pytest.mark.slow
def test_sweep_then_sessions_then_analyze_reproduces_speeds(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--bench", "sim", "--sessions-dir", str(sessions), *SHORT]) == 0
    assert "complete: 3 steps recorded, 3 analysed" in capsys.readouterr().out
    folder = next(sessions.iterdir())

    assert run(["sessions", "list", "--sessions-dir", str(sessions)]) == 0
    listing = capsys.readouterr().out
    assert folder.name in listing and "complete" in listing and "3/3" in listing
    assert run(["sessions", "show", str(folder)]) == 0
    assert "33220A" in capsys.readouterr().out

    before = _digest(folder)
    assert run(["analyze", str(folder), "--name", "again"]) == 0
    assert _digest(folder) == before  # raw data and the live analysis untouched
    live = pd.read_csv(folder / "speeds.csv")
    again = pd.read_csv(folder / "analyses" / "again" / "speeds.csv")
    pd.testing.assert_frame_equal(live, again)

    assert run(["analyze", str(folder), "--name", "bad", "--px-per-mm", "-1"]) == 2
    assert "tracking option px_per_mm" in capsys.readouterr().err
    assert not (folder / "analyses" / "bad").exists()
    assert run(["analyze", str(folder), "--name", "again"]) == 2  # never overwritten
    assert "already exists" in capsys.readouterr().err
    assert run(["resume", str(folder)]) == 2
    assert "already complete" in capsys.readouterr().err


@pytest.mark.slow
def test_analyze_with_other_calibration_scales_speeds(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    folder = next(sessions.iterdir())
    assert run(["analyze", str(folder), "--name", "half", "--px-per-mm", "20"]) == 0
    live = pd.read_csv(folder / "speeds.csv")["speed_mm_s"]
    half = pd.read_csv(folder / "analyses" / "half" / "speeds.csv")["speed_mm_s"]
    assert ((half - live / 2).abs() < 1e-6 + 1e-6 * live.abs()).all()


@pytest.mark.slow
def test_show_and_list_survive_bad_derived_tables(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    folder = next(sessions.iterdir())
    speeds = pd.read_csv(folder / "speeds.csv")
    speeds["speed_mm_s"] = float("nan")
    speeds.to_csv(folder / "speeds.csv", index=False)
    assert run(["sessions", "show", str(folder)]) == 0
    assert "0 of 3 analysed steps have a speed" in capsys.readouterr().out
    (folder / "speeds.csv").write_text("")
    assert run(["sessions", "show", str(folder)]) == 2
    assert "damaged" in capsys.readouterr().err
    assert run(["sessions", "list", "--sessions-dir", str(sessions)]) == 0
    assert "unreadable" in capsys.readouterr().out
