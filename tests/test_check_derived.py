"""Issue 30 item 5: `sessions check` verifies derived files against their sources and journal lines against the
plan and the limits; `--repair` rebuilds what it can from raw data (or voids the attempt for resume to redo)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from labrig.cli.main import run
from labrig.session.store import Session

SHORT = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    sessions = tmp_path_factory.mktemp("derived") / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    return next(sessions.iterdir())


@pytest.fixture
def copy(recorded, tmp_path) -> Path:
    target = tmp_path / "sessions" / recorded.name
    shutil.copytree(recorded, target)
    return target


def _step(folder: Path, index: int = 1) -> str:
    return Session(folder).steps()[index].step_id


def _edit_speeds(folder: Path) -> None:
    table = pd.read_csv(folder / "speeds.csv")
    slowest = table["speed_mm_s"].idxmin()
    table.loc[slowest, "speed_mm_s"] = table["speed_mm_s"].max() + 5.0  # now "the fastest"
    table.to_csv(folder / "speeds.csv", index=False)


def _edit_summary(folder: Path) -> None:
    path = folder / "tracks" / f"{_step(folder)}.json"
    summary = json.loads(path.read_text())
    summary["speed_mm_s"] += 3.0
    path.write_text(json.dumps(summary))


def _garble_track(folder: Path) -> None:
    (folder / "tracks" / f"{_step(folder)}.csv").write_text("garbage,\x00\x01\nnot,a,trajectory\n")


def _timestamps(folder: Path) -> Path:
    record = Session(folder).steps()[1]
    return folder / f"{record.video}.timestamps.csv"


def _delete_timestamps(folder: Path) -> None:
    _timestamps(folder).unlink()


def _garble_timestamps(folder: Path) -> None:
    path = _timestamps(folder)
    lines = path.read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    times = [t for _, t in rows][::-1]  # running backwards
    path.write_text("\n".join([lines[0], *(f"{f},{t}" for (f, _), t in zip(rows, times, strict=True))]) + "\n")


def _journal_edit(field: str, change) -> callable:
    def edit(folder: Path) -> None:
        step_id = _step(folder)
        journal = folder / "steps.jsonl"
        lines = []
        for line in journal.read_text().splitlines():
            data = json.loads(line)
            if data.get("step_id") == step_id:
                data[field] = change(data[field])
            lines.append(json.dumps(data))
        journal.write_text("\n".join(lines) + "\n")
    return edit


REBUILT = {"speeds.csv edited": _edit_speeds, "tracks json speed edited": _edit_summary,
           "tracks csv garbage": _garble_track}
REDONE = {"timestamps missing": _delete_timestamps, "timestamps garbled": _garble_timestamps,
          "journal frames wrong": _journal_edit("frames", lambda n: n + 7),
          "journal readback +5 kHz": _journal_edit("readback_freq_hz", lambda f: f + 5e3),
          "journal drive_on_s 99 s": _journal_edit("drive_on_s", lambda s: 99.0)}


def _speeds(folder: Path) -> dict[str, float]:
    table = pd.read_csv(folder / "speeds.csv")
    return dict(zip(table["step_id"], table["speed_mm_s"], strict=True))


@pytest.mark.parametrize("damage", list(REBUILT), ids=list(REBUILT))
def test_damaged_derived_files_are_found_and_rebuilt_from_raw_data(copy, capsys, damage):
    truth = _speeds(copy)
    table = pd.read_csv(copy / "speeds.csv")
    fastest_hz = float(table.loc[table["speed_mm_s"].idxmax(), "freq_hz"])
    REBUILT[damage](copy)
    capsys.readouterr()
    assert run(["sessions", "check", str(copy)]) == 2
    assert "intact" not in capsys.readouterr().out
    assert run(["sessions", "check", str(copy), "--repair"]) == 0
    assert run(["sessions", "check", str(copy)]) == 0
    rebuilt = _speeds(copy)
    assert rebuilt.keys() == truth.keys()
    assert all(abs(rebuilt[k] - truth[k]) < 1e-6 for k in truth), (rebuilt, truth)
    capsys.readouterr()
    assert run(["sessions", "show", str(copy)]) == 0
    assert f"fastest forward: {max(truth.values()):+.2f} mm/s at {fastest_hz / 1e3:g} kHz" in \
        capsys.readouterr().out.replace("\n", " ")


@pytest.mark.parametrize("damage", list(REDONE), ids=list(REDONE))
def test_a_step_that_disagrees_with_plan_limits_or_its_files_is_voided_and_recorded_again(copy, capsys, damage):
    step_id = _step(copy)
    REDONE[damage](copy)
    capsys.readouterr()
    assert run(["sessions", "check", str(copy)]) == 2
    out = capsys.readouterr().out
    assert f"step {step_id}" in out and "intact" not in out
    assert run(["sessions", "check", str(copy), "--repair"]) == 0
    assert step_id not in {r.step_id for r in Session(copy).steps()}
    assert run(["sessions", "check", str(copy)]) == 0
    assert run(["resume", str(copy), "--yes"]) == 0
    assert run(["sessions", "check", str(copy)]) == 0
    session = Session(copy)
    assert {r.step_id: r.attempt for r in session.steps()}[step_id] == 2
    assert sorted(_speeds(copy)) == sorted(s.step_id for s in session.manifest.plan.steps())
    assert (copy / "videos" / "damaged").is_dir()  # the untrusted attempt's files are kept aside
