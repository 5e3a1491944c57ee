"""Issue 29: `camera.backend = "opencv"` with a local video file records each step at the file's own frame rate, so
a session filmed from a file passes its integrity checks (`sessions check`) instead of failing every step as
"0.066 s long instead of 0.5 s". The file is rendered here: the simulator's robot (dot radius 8 px), noise, MJPG.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from video_fixtures import FPS, small_style

from labrig.bench_file import load_bench
from labrig.cli.main import run
from labrig.drivers.camera import CameraSettings, OpenCVCamera
from labrig.drivers.sim.synthvideo import steady_poses, write_synthetic_video
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.sweep import create_session, predictions_table, run_session, tracking_options

SPEED_MM_S = 3.0


def filmed_file(tmp_path: Path) -> Path:
    """A 320 x 240, 60 fps MJPG file of the robot walking at SPEED_MM_S (enough frames for two steps)."""
    poses = steady_poses(100, FPS, SPEED_MM_S, 10.0, start_px=(80.0, 120.0))
    return write_synthetic_video(tmp_path / "filmed.avi", poses, FPS, small_style(noise_sigma=4.0), "MJPG")


def test_a_file_source_plays_at_its_own_frame_rate(tmp_path: Path) -> None:
    settings = CameraSettings(fps=60, width=320, height=240, codec="MJPG")
    with OpenCVCamera(str(filmed_file(tmp_path)), settings) as camera:
        recording = camera.record(0.5, tmp_path / "step")
    assert recording.frames == 30
    # the file's own times: 1/60 s apart (the old driver stamped read times, 0.066 s for the whole step)
    assert np.allclose(np.diff(recording.timestamps_s), 1 / 60, atol=2e-3)
    assert recording.duration_s == pytest.approx(0.5, abs=1e-3)


def test_a_session_filmed_from_a_file_passes_sessions_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    video = filmed_file(tmp_path)
    text = (Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "sim.toml").read_text()
    camera = f'backend = "opencv"\nsource = {json.dumps(str(video))}'
    text = text.replace('backend = "sim"', camera).replace("width = 1280", "width = 320")
    bench_file = tmp_path / "file-camera.toml"
    bench_file.write_text(text.replace("height = 720", "height = 240"))
    bench = load_bench(bench_file)
    plan = SweepPlan(start_hz=30e3, stop_hz=31e3, step_hz=1e3, repeats=1, settle_s=0.05, record_s=0.5)
    profile = load_robot("60deg")
    session = create_session(tmp_path / "sessions", "60deg", profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    run_session(session, command="test")
    assert session.manifest.status == "complete"
    speeds = pd.read_csv(session.path / "speeds.csv")
    assert len(speeds) == 2  # no step set aside as damaged
    assert speeds["speed_mm_s"].to_numpy() == pytest.approx([SPEED_MM_S, SPEED_MM_S], rel=0.01)
    capsys.readouterr()
    assert run(["sessions", "check", str(session.path)]) == 0
    assert "is intact" in capsys.readouterr().out
