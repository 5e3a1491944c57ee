"""The session store: durable journal, torn-line tolerance, never-overwritten raw names, derived speeds."""

import json
from datetime import UTC, datetime

import pandas as pd
import pytest

from labrig.bench_file import load_bench
from labrig.errors import SessionError
from labrig.plan import SweepPlan
from labrig.session import Session, SessionManifest, StepRecord


def _manifest(session_id="20260101T000000Z_60deg"):
    now = datetime.now(UTC)
    return SessionManifest(session_id=session_id, created_utc=now, updated_utc=now, robot_name="60deg",
                           robot={"name": "60deg"}, bench=load_bench("sim"),
                           plan=SweepPlan(start_hz=10e3, stop_hz=12e3, repeats=1))


def _record(step_id="r01_0010000Hz", freq=10e3, video=None):
    video = video or f"videos/{step_id}.a1.avi"
    now = datetime.now(UTC)
    return StepRecord(step_id=step_id, run=1, index=0, freq_hz=freq, volts=75, generator_vpp=7.5,
                      readback_freq_hz=freq, readback_vpp=7.5, readback_load_ohm=float("inf"), output_on_utc=now,
                      output_off_utc=now, drive_on_s=1.5, output_off_confirmed=True, video=video,
                      video_sha256="0" * 64, video_format="MJPG", frames=60, fps=60.0)


def test_create_open_and_journal(tmp_path):
    session = Session.create(tmp_path, _manifest())
    assert {p.name for p in session.path.iterdir()} >= {"session.json", "steps.jsonl", "videos", "tracks", "analyses"}
    session.append_step(_record())
    reopened = Session.open(session.path)
    assert [r.step_id for r in reopened.steps()] == ["r01_0010000Hz"]
    assert reopened.manifest.plan.n_steps == 3


def test_torn_last_line_is_skipped_and_repaired(tmp_path):
    session = Session.create(tmp_path, _manifest())
    session.append_step(_record())
    with open(session.journal_path, "a") as handle:
        handle.write(_record("r01_0011000Hz", 11e3).model_dump_json()[:40])  # crash mid-write
    assert [r.step_id for r in session.steps()] == ["r01_0010000Hz"]
    session.append_step(_record("r01_0012000Hz", 12e3))
    assert [r.step_id for r in session.steps()] == ["r01_0010000Hz", "r01_0012000Hz"]


def test_duplicate_journal_lines_count_once(tmp_path):
    session = Session.create(tmp_path, _manifest())
    session.append_step(_record())
    session.append_step(_record())
    assert len(session.steps()) == 1


def test_video_stem_never_reuses_a_name(tmp_path):
    session = Session.create(tmp_path, _manifest())
    first = session.video_stem("r01_0010000Hz")
    assert first.name == "r01_0010000Hz.a1"
    (first.parent / (first.name + ".avi")).write_bytes(b"x")
    assert session.video_stem("r01_0010000Hz").name == "r01_0010000Hz.a2"


def test_rebuild_speeds_joins_journal_summaries_and_predictions(tmp_path):
    session = Session.create(tmp_path, _manifest())
    session.write_predictions(pd.DataFrame({"freq_hz": [10e3, 11e3], "speed_mm_s": [1.5, 2.5], "grid": "plan"}))
    session.append_step(_record())
    session.append_step(_record("r01_0011000Hz", 11e3))
    track = pd.DataFrame({"frame": [0], "t_s": [0.0], "x_px": [1.0], "y_px": [1.0], "x_mm": [0.1], "y_mm": [0.1],
                          "found": [True], "quality": [1.0]})
    session.write_step_analysis(session.path, "r01_0010000Hz", track,
                                {"speed_mm_s": 1.2, "speed_se_mm_s": 0.1, "frames": 60, "frames_found": 60})
    table = session.rebuild_speeds()
    assert list(table.columns[:8]) == ["run", "freq_hz", "volts", "speed_mm_s", "speed_se_mm_s", "frames",
                                       "frames_found", "predicted_speed_mm_s"]
    assert len(table) == 1 and table.loc[0, "predicted_speed_mm_s"] == 1.5
    assert pd.read_csv(session.path / "speeds.csv").loc[0, "speed_mm_s"] == 1.2
    assert json.loads((session.path / "tracks" / "r01_0010000Hz.json").read_text())["frames"] == 60


def test_open_refuses_non_sessions_and_damaged_manifests(tmp_path):
    with pytest.raises(SessionError, match="not a labrig session"):
        Session.open(tmp_path)
    session = Session.create(tmp_path, _manifest())
    (session.path / "session.json").write_text("{ not json")
    with pytest.raises(SessionError, match="damaged"):
        Session.open(session.path)


def test_analysis_names_are_checked(tmp_path):
    session = Session.create(tmp_path, _manifest())
    assert session.analysis_root("fit-kappa") == session.path / "analyses" / "fit-kappa"
    with pytest.raises(SessionError, match="folder name"):
        session.analysis_root("../escape")


def test_status_closes_the_invocation(tmp_path):
    session = Session.create(tmp_path, _manifest())
    manifest = session.set_status("interrupted", "Ctrl-C")
    assert manifest.status == "interrupted" and manifest.status_detail == "Ctrl-C"


def test_ids_and_names_are_plain_folder_names(tmp_path):
    with pytest.raises(ValueError, match="session_id"):
        _manifest(session_id="../escape")
    from labrig.session.ids import new_session_id

    now = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    assert new_session_id("../../.my 60°/x", now) == "20260102T030405Z_my-60-x"
    assert new_session_id("...", now) == "20260102T030405Z_robot"


def test_a_hostile_journal_line_is_an_error_naming_line_and_field(tmp_path):
    session = Session.create(tmp_path, _manifest())
    session.append_step(_record())
    line = json.loads(_record().model_dump_json())
    line["step_id"] = "/tmp/evil"
    with open(session.journal_path, "a") as handle:
        handle.write(json.dumps(line) + "\n" + "not json at all\n")
    with pytest.raises(SessionError, match=r"steps.jsonl line 2: field step_id: '/tmp/evil' is not a step id"):
        session.steps()
