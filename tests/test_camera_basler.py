"""The Basler backend against pylon's own camera emulation (`PYLON_CAMEMU=1`, shipped in the pypylon wheel):
GenICam settings read back, frame counters beside the video, dropped frames reported, scene frames replayed
and tracked at the speed they were rendered with, and a sim sweep filmed by the emulated camera."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

os.environ.setdefault("PYLON_CAMEMU", "1")  # before pylon's transport layers start

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("pypylon", reason="the basler extra is not installed (pip install -e '.[basler]')")

from labrig.analysis.tracking import TrackOptions, analyze_video  # noqa: E402
from labrig.bench_file import load_bench  # noqa: E402
from labrig.drivers.camera.base import CameraError, CameraWarning  # noqa: E402
from labrig.drivers.camera.basler import BaslerCamera, BaslerSettings, GrabbedFrame  # noqa: E402
from labrig.drivers.camera.writer import read_timestamps_csv  # noqa: E402
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle  # noqa: E402
from labrig.plan import SweepPlan  # noqa: E402
from labrig.robot import load_robot  # noqa: E402
from labrig.sweep import create_session, predictions_table, run_session, tracking_options  # noqa: E402

EMULATED_SERIAL = "0815-0000"
SMALL = BaslerSettings(fps=50.0, width=320, height=240, codec="FFV1", exposure_us=1500.0)


def test_settings_are_set_and_read_back_through_genicam() -> None:
    wanted = SMALL.model_copy(update={"offset_x": 16, "offset_y": 8})
    with BaslerCamera(EMULATED_SERIAL, wanted) as camera:
        assert camera.settings == wanted
        details = camera.details()
        assert details["model"] == "Emulation" and details["serial"] == EMULATED_SERIAL
        assert "320x240 at offset (16, 8)" in details["settings"] and "1500 µs" in details["settings"]
        assert "Emulation serial 0815-0000" in camera.describe()


def test_an_unknown_serial_names_what_was_found() -> None:
    with pytest.raises(CameraError, match=f"no Basler camera with serial 123.*found: Emulation {EMULATED_SERIAL}"):
        BaslerCamera("123", SMALL).open()


def test_a_rate_the_exposure_cannot_reach_is_refused() -> None:
    with pytest.raises(CameraError, match="runs at .* not the requested 50.*shorten camera.exposure_us"):
        BaslerCamera(EMULATED_SERIAL, SMALL.model_copy(update={"exposure_us": 30_000.0})).open()


def test_a_size_beyond_the_sensor_is_refused_in_one_line() -> None:
    with pytest.raises(CameraError, match="refused Width = 5000.*camera.width") as info:
        BaslerCamera(EMULATED_SERIAL, SMALL.model_copy(update={"width": 5000})).open()
    assert "\n" not in str(info.value)


def _scene_feed(style: SceneStyle, start_px: tuple[float, float], speed_px_s: float):
    renderer = SceneRenderer(style)
    origin: list[float] = []

    def feed(times_s: np.ndarray) -> list[np.ndarray]:
        origin[:] = origin or [float(times_s[0])]
        return [renderer.render(start_px[0] + speed_px_s * (t - origin[0]), start_px[1]) for t in times_s]

    return feed


@pytest.mark.slow
def test_replayed_scene_frames_track_at_the_rendered_speed(tmp_path: Path) -> None:
    style = SceneStyle(width=320, height=240, px_per_mm=10.0, noise_sigma=2.0, seed=3)
    speed_mm_s = 12.0
    feed = _scene_feed(style, (60.0, 120.0), speed_mm_s * style.px_per_mm)
    with BaslerCamera(EMULATED_SERIAL, SMALL, image_feed=feed) as camera:
        seen: list[int] = []
        camera.add_frame_callback(lambda index, frame, t_s: seen.append(index))
        recording = camera.record(0.8, tmp_path / "step")
    assert recording.frames == 40 and seen == list(range(40)) and recording.dropped_frames == 0
    assert recording.clock == "nominal"  # the emulation's timestamps read 0: counter / fps
    counters = pd.read_csv(recording.path.parent / (recording.path.name + ".frames.csv"))
    assert list(counters["block_id"]) == list(range(40))
    assert read_timestamps_csv(recording.timestamps_path) == pytest.approx(np.arange(40) / 50.0)
    summary = analyze_video(recording.path, TrackOptions(px_per_mm=style.px_per_mm)).summary
    assert summary.frames_found == 40 and summary.speed_mm_s == pytest.approx(speed_mm_s, rel=0.01)


def test_mono12_is_kept_as_16_bit_frames(tmp_path: Path) -> None:
    style = SceneStyle(width=320, height=240, seed=4)
    settings = SMALL.model_copy(update={"pixel_format": "Mono12"})
    with BaslerCamera(EMULATED_SERIAL, settings, image_feed=_scene_feed(style, (100.0, 100.0), 0.0)) as camera:
        recording = camera.record(0.1, tmp_path / "step")
    assert recording.format == "images" and recording.path.name == "step.frames"
    import cv2

    first = cv2.imread(str(sorted(recording.path.iterdir())[0]), cv2.IMREAD_UNCHANGED)
    assert first.dtype == np.uint16 and 2000 < first.max() <= 4095  # 12-bit values, not 8-bit ones


def test_a_counter_gap_is_a_dropped_frame_reported_and_visible_in_the_timestamps(tmp_path: Path) -> None:
    camera = BaslerCamera(EMULATED_SERIAL, SMALL)
    image = np.zeros((240, 320), np.uint8)
    frames = [GrabbedFrame(image, block, 0, float(block)) for block in (0, 1, 2, 4, 5)]
    with pytest.warns(CameraWarning, match="dropped 1 frame"):
        recording = camera._write(frames, tmp_path / "step")
    assert recording.dropped_frames == 1 and recording.frames == 5
    assert read_timestamps_csv(recording.timestamps_path) == pytest.approx([0, 0.02, 0.04, 0.08, 0.1])


@pytest.mark.slow
def test_sim_sweep_filmed_by_the_emulated_basler_matches_the_sim_robot(tmp_path: Path) -> None:
    bench = load_bench(_basler_sim_bench(tmp_path))
    plan = SweepPlan(start_hz=30e3, stop_hz=40e3, step_hz=5e3, repeats=1, settle_s=0.2, record_s=0.5)
    profile = load_robot("60deg")
    session = create_session(tmp_path, "60deg", profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    with warnings.catch_warnings():
        warnings.simplefilter("error", CameraWarning)  # no dropped frames
        run_session(session, command="test")
    assert "basler Emulation serial 0815-0000" in session.manifest.instruments["camera"]
    speeds = pd.read_csv(session.path / "speeds.csv").set_index("step_id")
    assert session.manifest.status == "complete" and len(speeds) == plan.n_steps
    for record in session.steps():
        truth = record.sim_true_speed_mm_s
        assert speeds.loc[record.step_id, "speed_mm_s"] == pytest.approx(truth, rel=0.01, abs=0.05)
        assert (session.path / record.video).with_name(Path(record.video).name + ".frames.csv").is_file()
    assert max(abs(r.sim_true_speed_mm_s) for r in session.steps()) > 5.0


@pytest.mark.slow
def test_basler_sim_sweep_tracks_the_fastest_step_at_31_khz(tmp_path: Path) -> None:
    """Issue 29: after a slow step the output stayed on while the Basler file was written, and the sim world then
    moved the robot over that whole span at the next step's speed (29.4 mm/s): it left the field, no dot found."""
    bench = load_bench(_basler_sim_bench(tmp_path, calibrated_robots=True))
    plan = SweepPlan(start_hz=30e3, stop_hz=31e3, step_hz=1e3, repeats=1, settle_s=0.2, record_s=0.5)
    profile = load_robot("60deg")
    session = create_session(tmp_path, "60deg", profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    run_session(session, command="test")
    speeds = pd.read_csv(session.path / "speeds.csv").set_index("step_id")
    fastest = max(session.steps(), key=lambda r: abs(r.sim_true_speed_mm_s))
    assert fastest.freq_hz == 31e3 and fastest.sim_true_speed_mm_s > 25.0  # the profile's peak
    for record in session.steps():
        assert speeds.loc[record.step_id, "frames_found"] == 30
        assert speeds.loc[record.step_id, "speed_mm_s"] == pytest.approx(record.sim_true_speed_mm_s, rel=0.01)


def _basler_sim_bench(tmp_path: Path, calibrated_robots: bool = False) -> Path:
    text = (Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "sim.toml").read_text()
    if not calibrated_robots:
        # the bench-wide gap only: the paper-calibrated robots walk fast only in a 1-kHz band, this test wants 35 kHz
        text = text.split("\n[sim.robots.")[0]
    bench_file = tmp_path / "basler-sim.toml"
    bench_file.write_text(text.replace('backend = "sim"', 'backend = "basler"\nexposure_us = 1000.0\n'
                                                          f'serial = "{EMULATED_SERIAL}"'))
    return bench_file


def test_bench_check_lists_the_cameras_model_serial_and_settings(tmp_path: Path, capsys) -> None:
    from labrig.cli.main import run

    assert run(["bench", "check", "--bench", str(_basler_sim_bench(tmp_path))]) == 0
    out = " ".join(capsys.readouterr().out.split())
    for row in ("camera model │ Emulation", f"camera serial │ {EMULATED_SERIAL}", "exposure 1000 µs", "Mono8",
                "1280x720 at offset (0, 0), 60 fps", "OFF (confirmed)"):
        assert row in out, row
