"""Issue 9: nothing damaged or foreign is journaled as good, resume verifies what it trusts, and bench files with
non-finite numbers or an impossible gain are refused. Resume and dry runs are driven through the CLI."""

from __future__ import annotations

import json
import shutil
from importlib import resources

import pytest
from runner_helpers import (
    assert_complete_and_consistent,
    at_phase,
    fails_then_resumes,
    new_session,
    raise_in,
    run,
    sim_bench,
)

from labrig.cli.main import run as cli
from labrig.integrity import DamagedRecording, frames_in_file
from labrig.rig import ForeignChange
from labrig.runner import RunnerHooks
from labrig.session.store import Session


def _interrupted(tmp_path, at_step: int = 4, **kwargs) -> Session:
    session = new_session(tmp_path, **kwargs)
    with pytest.raises(KeyboardInterrupt):
        run(session, RunnerHooks(phase=raise_in("configure", at_step, KeyboardInterrupt())))
    return session


def test_resume_redoes_a_truncated_and_a_deleted_video_keeping_the_damaged_file(tmp_path, capsys):
    session = _interrupted(tmp_path)
    first, second = session.steps()[:2]
    truncated = session.path / first.video
    truncated.write_bytes(truncated.read_bytes()[: truncated.stat().st_size // 2])
    (session.path / second.video).unlink()
    assert cli(["resume", str(session.path)]) == 0
    assert "complete" in capsys.readouterr().out
    speeds = assert_complete_and_consistent(session)
    by_id = {r.step_id: r for r in session.steps()}
    assert by_id[first.step_id].attempt == 2 and by_id[second.step_id].attempt == 2
    assert (session.path / "videos" / "damaged" / truncated.name).is_file()  # kept aside, never deleted
    assert speeds["speed_mm_s"].notna().all()
    summaries = session.step_summaries(session.path)
    assert summaries[first.step_id]["video"] == by_id[first.step_id].video.rsplit("/", 1)[-1]


def test_a_complete_session_with_a_deleted_video_is_resumed_and_analyze_skips_it(tmp_path, capsys):
    """Issue 9 item 8: a 'complete' session whose video went missing is not complete: resume records that step
    again; analyze leaves the untrusted video out and says why."""
    from labrig.plan import SweepPlan

    session = new_session(tmp_path, SweepPlan(start_hz=30e3, stop_hz=32e3, step_hz=1e3, repeats=1, settle_s=0.1,
                                              record_s=0.3))
    run(session)
    assert session.manifest.status == "complete"
    gone = session.steps()[1]
    (session.path / gone.video).unlink()
    assert cli(["analyze", str(session.path), "--name", "again", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert f"step {gone.step_id} not analysed: its video is missing" in " ".join(out.split())
    assert cli(["resume", str(session.path)]) == 0
    redone = {r.step_id: r for r in session.steps()}[gone.step_id]
    assert redone.attempt == 2 and (session.path / redone.video).is_file()
    assert session.manifest.status == "complete"
    assert_complete_and_consistent(session)


def test_a_recording_cut_short_is_never_journaled(tmp_path):
    """As when the disk fills during a recording: the writer's own count says 30 frames, the file holds fewer."""
    session = new_session(tmp_path)
    bench = sim_bench(session)

    def truncate_newest():
        newest = max((session.path / "videos").glob("*.avi"), key=lambda p: p.stat().st_mtime)
        newest.write_bytes(newest.read_bytes()[: newest.stat().st_size * 2 // 3])
        assert frames_in_file(newest) < 30

    fails_then_resumes(session, bench, at_phase("verify", 1, truncate_newest), DamagedRecording,
                       "holds .* of its 30 frames")


def test_a_journal_line_for_a_step_not_in_the_plan_is_refused(tmp_path, capsys):
    session = _interrupted(tmp_path)
    line = json.loads(session.journal_path.read_text().splitlines()[0])
    line["step_id"] = "r09_0099000Hz"
    line["video"] = "videos/r09_0099000Hz.a1.avi"  # a well-formed line (its own video): only the plan refuses it
    with open(session.journal_path, "a") as journal:
        journal.write(json.dumps(line) + "\n")
    assert cli(["resume", str(session.path)]) == 2
    assert "r09_0099000Hz, which is not in the session's plan" in capsys.readouterr().err


def test_an_edited_plan_in_session_json_is_refused(tmp_path, capsys):
    session = _interrupted(tmp_path)
    manifest = json.loads((session.path / "session.json").read_text())
    manifest["plan"]["volts"] = 90.0
    (session.path / "session.json").write_text(json.dumps(manifest))
    assert cli(["resume", str(session.path)]) == 2
    assert "changed after the sweep started" in capsys.readouterr().err
    assert len(session.steps()) == 3


def test_resume_applies_the_stricter_limit_of_the_bench_file(tmp_path, capsys):
    bench_file = tmp_path / "mybench.toml"
    shutil.copy(resources.files("labrig.bench_files").joinpath("sim.toml"), bench_file)
    assert cli(["run-sweep", "--robot", "60deg", "--bench", str(bench_file), "--sessions-dir", str(tmp_path / "s"),
                "--start", "30k", "--stop", "30k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s",
                "--dry-run"]) == 0
    session = _interrupted(tmp_path / "x", at_step=2)
    manifest = session.manifest
    manifest.bench_source = str(bench_file)
    session.save_manifest(manifest)
    bench_file.write_text(bench_file.read_text().replace("max_pzt_volts = 100.0", "max_pzt_volts = 50.0"))
    capsys.readouterr()
    assert cli(["resume", str(session.path)]) == 2
    err = capsys.readouterr().err
    assert "exceeds safety.max_pzt_volts = 50 V" in err and "tightened in" in err
    bench_file.write_text(bench_file.read_text().replace("max_pzt_volts = 50.0", "max_pzt_volts = 100.0"))
    assert cli(["resume", str(session.path)]) == 0
    assert_complete_and_consistent(session)


def test_a_foreign_reset_during_a_recording_voids_the_step(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)

    someone_resets = at_phase("record", 1, lambda: bench.world.emulator.handle("*RST"))  # another program, a glitch
    fails_then_resumes(session, bench, someone_resets, ForeignChange, "changed during the recording")


def test_after_a_reset_between_steps_the_load_is_prepared_again_before_the_amplitude(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)

    # *RST puts the load back to 50 Ω: 7.5 Vpp would be 15 Vpp into high-Z
    run(session, RunnerHooks(phase=at_phase("configure", 1, lambda: bench.world.emulator.handle("*RST"))), bench=bench)
    assert_complete_and_consistent(session)
    assert all(r.readback_load_ohm == float("inf") and r.readback_vpp == pytest.approx(7.5)
               for r in session.steps())
    assert "preparing it again before programming the amplitude" in (session.path / "protocol.log").read_text()


@pytest.mark.parametrize(("old", "new", "message"), [
    ("input_impedance_ohm = 1e6", "input_impedance_ohm = inf",
     "amplifier.input_impedance_ohm: Input should be a finite"),
    ("max_drive_on_s = 30.0", "max_drive_on_s = inf", "safety.max_drive_on_s: Input should be a finite"),
    ("gain_v_per_v = 20.0", "gain_v_per_v = 1000.0", "outside the amplifier's documented range"),
])
def test_bench_files_with_non_finite_numbers_or_an_impossible_gain_are_refused(tmp_path, capsys, old, new, message):
    text = resources.files("labrig.bench_files").joinpath("sim.toml").read_text()
    bench_file = tmp_path / "bad.toml"
    bench_file.write_text(text.replace(old, new))
    assert cli(["run-sweep", "--robot", "60deg", "--bench", str(bench_file), "--dry-run",
                "--sessions-dir", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) <= 2
