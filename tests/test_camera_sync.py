"""Recordings started on the generator's trigger (`camera.start_on = "sync"`): the camera side, and the runner's
sync-triggered recording inside the drive-on span of the emulator's timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from labrig.bench_file import load_bench
from labrig.drivers.camera.base import CameraError, CameraSettings
from labrig.drivers.camera.folder import FolderCamera
from labrig.drivers.camera.sim import SimCamera
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.sweep import create_session, make_bench, predictions_table, run_session, tracking_options

SETTINGS = CameraSettings(fps=50.0, width=64, height=48, codec="MJPG")
HAS_TIMELINE = hasattr(Emulator33220A, "carrying") and hasattr(Emulator33220A, "timeline")


def _still(times_s: np.ndarray) -> np.ndarray:
    return np.column_stack([np.full(len(times_s), 32.0), np.full(len(times_s), 24.0), np.zeros(len(times_s))])


def test_sim_camera_starts_the_delay_after_the_trigger(tmp_path: Path) -> None:
    seen: list[float] = []
    with SimCamera(SETTINGS, motion=_still) as camera:
        camera.add_frame_callback(lambda index, frame, t_s: seen.append(t_s))
        camera.arm(0.2, tmp_path / "step", start="sync", delay_s=0.3)
        camera.advance(1.0)  # the drive is switched on, then the trigger comes at t = 1.0
        camera.trigger(1.0)
        camera.advance(0.3)
        recording = camera.finish()
    assert recording.started_at_s == pytest.approx(1.3) and recording.frames == 10
    assert seen == pytest.approx(list(1.3 + np.arange(10) / 50.0))
    assert camera.now_s() == pytest.approx(1.5)


def test_sim_camera_without_a_trigger_fails_and_leaves_no_file(tmp_path: Path) -> None:
    with SimCamera(SETTINGS, motion=_still) as camera:
        camera.arm(0.2, tmp_path / "step", start="sync", delay_s=0.1)
        camera.trigger(None)  # the rig saw no trigger on the generator
        with pytest.raises(CameraError, match="none arrived"):
            camera.finish()
        with pytest.raises(CameraError, match="no armed recording"):
            camera.finish()
    assert list(tmp_path.iterdir()) == []


def test_a_camera_without_a_trigger_input_refuses_sync(tmp_path: Path) -> None:
    with FolderCamera(tmp_path, settings=SETTINGS) as camera:
        with pytest.raises(CameraError, match="start_on = 'time'"):
            camera.arm(0.2, tmp_path / "videos" / "step", start="sync")


def test_time_mode_records_from_the_trigger_call(tmp_path: Path) -> None:
    with SimCamera(SETTINGS, motion=_still) as camera:
        camera.arm(0.1, tmp_path / "a")
        camera.advance(0.5)
        camera.trigger()
        assert camera.finish().started_at_s == pytest.approx(0.5)
        assert camera.record(0.1, tmp_path / "b").started_at_s == pytest.approx(0.6)


def _sync_bench(tmp_path: Path) -> Path:
    text = (Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "sim.toml").read_text()
    path = tmp_path / "sync-sim.toml"
    path.write_text(text.replace('backend = "sim"', 'backend = "sim"\nstart_on = "sync"'))
    return path


@pytest.mark.skipif(not HAS_TIMELINE, reason="needs Emulator33220A.carrying/timeline (the emulator branch)")
def test_sync_recording_starts_after_the_drive_is_on_and_stops_before_it_goes_off(tmp_path: Path) -> None:
    plan = SweepPlan(start_hz=30e3, stop_hz=40e3, step_hz=5e3, repeats=1, settle_s=0.2, record_s=0.4)
    profile, bench_config = load_robot("60deg"), load_bench(_sync_bench(tmp_path))
    session = create_session(tmp_path, "60deg", profile, bench_config, plan, tracking_options(bench_config))
    session.write_predictions(predictions_table(profile, plan))
    bench = make_bench(session.manifest, realtime=False)
    frames: list[float] = []

    def attach(phase: str, step) -> None:
        if phase == "configure" and not frames and bench.camera is not None:
            bench.camera.add_frame_callback(lambda index, frame, t_s: frames.append(t_s))

    from labrig.runner import RunnerHooks

    run_session(session, hooks=RunnerHooks(phase=attach), bench=bench, command="test")
    emulator = bench.world.emulator
    events = emulator.timeline
    fps = bench_config.camera.fps
    starts = np.array(frames).reshape(plan.n_steps, -1)
    for step, times in zip(session.steps(), starts):
        first, end = times[0], times[-1] + 1.0 / fps
        drive_on = max(e.t for e in events if e.kind == "burst_start" and e.t <= first)
        drive_off = min(e.t for e in events if e.kind == "output_off" and e.t >= first)
        assert drive_on < first and end <= drive_off + 1e-9
        assert first - drive_on == pytest.approx(plan.settle_s)
        assert emulator.carrying(first, end) == pytest.approx(1.0)
        assert step.camera_start_on == "sync"
    truth = {r.step_id: r.sim_true_speed_mm_s for r in session.steps()}
    assert any(abs(v) > 1.0 for v in truth.values())  # the robot really walked while the camera filmed
    measured = pd.read_csv(session.path / "speeds.csv").set_index("step_id")["speed_mm_s"]
    for step_id, speed in truth.items():  # it walked only while the burst carried the drive, the whole recording
        assert measured[step_id] == pytest.approx(speed, rel=0.01, abs=0.05)
    assert session.manifest.bench.camera.start_on == "sync"


def test_a_failing_frame_callback_is_dropped_and_the_recording_kept(tmp_path: Path) -> None:
    from labrig.drivers.camera.base import CameraWarning

    def broken(index: int, frame: np.ndarray, t_s: float) -> None:
        raise ValueError("viewer closed")

    kept: list[int] = []
    with SimCamera(SETTINGS, motion=_still) as camera:
        camera.add_frame_callback(broken)
        camera.add_frame_callback(lambda index, frame, t_s: kept.append(index))
        with pytest.warns(CameraWarning, match="'broken' failed"):
            recording = camera.record(0.1, tmp_path / "step")
    assert recording.frames == 5 and kept == list(range(5))
