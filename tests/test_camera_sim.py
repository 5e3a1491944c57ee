"""The simulated camera: clock continuity, motion callback contract, real files, fault injection."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from labrig.drivers.camera import CameraError, CameraSettings, SimCamera
from labrig.drivers.camera.writer import read_timestamps_csv, sha256_file

SMALL = CameraSettings(fps=60, width=320, height=240, codec="FFV1")


class DiskRenderer:
    """Stand-in renderer: a bright disk of radius 6 px at the pose on a dark floor; remembers its calls."""

    def __init__(self, width: int = 320, height: int = 240) -> None:
        self.yy, self.xx = np.mgrid[0:height, 0:width]
        self.calls: list[tuple[float, float, float, float, np.ndarray]] = []

    def render(self, x_px: float, y_px: float, heading_rad: float, t_s: float, velocity_px_s: np.ndarray) -> np.ndarray:
        self.calls.append((x_px, y_px, heading_rad, t_s, np.asarray(velocity_px_s)))
        inside = (self.xx - x_px) ** 2 + (self.yy - y_px) ** 2 <= 36
        return np.where(inside, 230, 20).astype(np.uint8)


class LineMotion:
    """x = 50 + speed·t, y = 120: records every times array it is called with."""

    def __init__(self, speed_px_s: float = 60.0) -> None:
        self.speed = speed_px_s
        self.calls: list[np.ndarray] = []

    def __call__(self, times_s: np.ndarray) -> np.ndarray:
        self.calls.append(np.array(times_s))
        return np.column_stack([50 + self.speed * times_s, np.full_like(times_s, 120.0), np.zeros_like(times_s)])


def _centroids(path: Path) -> list[tuple[float, float]]:
    capture = cv2.VideoCapture(str(path))
    found = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return found
        ys, xs = np.nonzero(frame[..., 0] > 128)
        found.append((float(xs.mean()), float(ys.mean())))


def test_virtual_recording_writes_the_motion_and_keeps_the_clock_continuous(tmp_path: Path) -> None:
    motion, renderer = LineMotion(), DiskRenderer()
    with SimCamera(SMALL, motion, renderer) as camera:
        first = camera.record(0.5, tmp_path / "step_a")
        camera.advance(1.0)
        second = camera.record(0.25, tmp_path / "step_b")
        assert camera.now_s() == pytest.approx(1.75)
    assert first.frames == 30 and second.frames == 15
    assert first.path == tmp_path / "step_a.mkv" and first.format == "FFV1" and first.clock == "virtual"
    assert first.started_at_s == 0.0 and second.started_at_s == pytest.approx(1.5)
    assert np.allclose(motion.calls[0], np.arange(30) / 60) and np.allclose(motion.calls[1], 1.5 + np.arange(15) / 60)
    assert read_timestamps_csv(first.timestamps_path) == pytest.approx(np.arange(30) / 60, abs=1e-9)
    assert first.sha256 == sha256_file(first.path)
    # The dot in the file follows x = 50 + 60 t, 1 px per frame.
    xs = [x for x, _ in _centroids(second.path)]
    assert np.allclose(xs, 50 + 60 * (1.5 + np.arange(15) / 60), atol=0.05)


def test_renderer_gets_velocity_from_the_poses(tmp_path: Path) -> None:
    renderer = DiskRenderer()
    with SimCamera(SMALL, LineMotion(speed_px_s=90.0), renderer) as camera:
        camera.record(0.1, tmp_path / "v")
    velocities = np.array([call[4] for call in renderer.calls])
    assert np.allclose(velocities, [90.0, 0.0])


def test_realtime_clock_paces_frames_to_wall_time(tmp_path: Path) -> None:
    settings = CameraSettings(fps=30, width=320, height=240, codec="MJPG")
    motion = LineMotion()
    with SimCamera(settings, motion, DiskRenderer(), clock="realtime") as camera:
        before = time.monotonic()
        rec = camera.record(0.2, tmp_path / "rt")
        elapsed = time.monotonic() - before
    assert rec.frames == 6 and rec.clock == "monotonic" and rec.path.suffix == ".avi"
    assert elapsed >= 5 / 30 * 0.95
    assert before <= rec.started_at_s <= before + 0.1
    steps = np.diff(rec.timestamps_s)
    assert np.all(steps > 0) and np.median(steps) == pytest.approx(1 / 30, rel=0.3)
    assert [float(c[0]) for c in motion.calls] == pytest.approx([rec.started_at_s + t for t in rec.timestamps_s])


def test_fail_next_fails_one_recording_and_leaves_no_file(tmp_path: Path) -> None:
    with SimCamera(SMALL, LineMotion(), DiskRenderer()) as camera:
        camera.fail_next("USB link reset")
        with pytest.raises(CameraError, match="USB link reset"):
            camera.record(0.2, tmp_path / "broken")
        assert list(tmp_path.iterdir()) == []
        assert camera.now_s() == pytest.approx(0.2)  # the failed recording still took its time
        rec = camera.record(0.2, tmp_path / "broken")  # same name is free: nothing was left behind
    assert rec.frames == 12 and rec.started_at_s == pytest.approx(0.2)


def test_bad_motion_output_is_a_camera_error(tmp_path: Path) -> None:
    with SimCamera(SMALL, lambda t: np.zeros((len(t), 2)), DiskRenderer()) as camera:
        with pytest.raises(CameraError, match="N×3"):
            camera.record(0.1, tmp_path / "m")
    with SimCamera(SMALL, lambda t: np.full((len(t), 3), np.nan), DiskRenderer()) as camera:
        with pytest.raises(CameraError, match="finite"):
            camera.record(0.1, tmp_path / "m")
    assert list(tmp_path.iterdir()) == []


def test_renderer_of_the_wrong_size_is_a_camera_error(tmp_path: Path) -> None:
    with SimCamera(SMALL, LineMotion(), DiskRenderer(width=64, height=48)) as camera:
        with pytest.raises(CameraError, match="320x240"):
            camera.record(0.1, tmp_path / "r")
    assert list(tmp_path.iterdir()) == []


def test_argument_and_state_errors(tmp_path: Path) -> None:
    camera = SimCamera(SMALL, LineMotion(), DiskRenderer())
    with pytest.raises(CameraError, match="not open") as excinfo:
        camera.record(0.1, tmp_path / "x")
    assert excinfo.value.fix == "call open() first or use it in a with-block"
    assert str(excinfo.value) == f"{excinfo.value.problem} — {excinfo.value.fix}" and "\n" not in str(excinfo.value)
    with camera:
        for bad in (0, -1.0, float("nan"), float("inf")):
            with pytest.raises(CameraError, match="duration"):
                camera.record(bad, tmp_path / "x")
        with pytest.raises(CameraError, match="advance"):
            camera.advance(-1)
    with pytest.raises(CameraError, match="clock"):
        SimCamera(SMALL, LineMotion(), DiskRenderer(), clock="wall")  # type: ignore[arg-type]
    assert "320x240 @ 60 fps" in camera.describe() and "virtual" in camera.describe()


def test_recording_never_replaces_an_existing_one(tmp_path: Path) -> None:
    with SimCamera(SMALL, LineMotion(), DiskRenderer()) as camera:
        first = camera.record(0.1, tmp_path / "s")
        before = first.path.read_bytes()
        with pytest.raises(CameraError, match="already exists"):
            camera.record(0.1, tmp_path / "s")
    assert first.path.read_bytes() == before


def test_destination_folder_is_created(tmp_path: Path) -> None:
    with SimCamera(SMALL, LineMotion(), DiskRenderer()) as camera:
        rec = camera.record(0.05, tmp_path / "videos" / "deep" / "s")
    assert rec.path.is_file() and rec.timestamps_path.is_file()


# --- with the real scene renderer (labrig.drivers.sim.scene) -------------------------------------------------


def test_real_scene_renderer_puts_the_dot_where_motion_says(tmp_path: Path) -> None:
    from labrig.drivers.sim.scene import SceneRenderer, SceneStyle

    style = SceneStyle(width=320, height=240, background_texture=0, grid_mm=0, specks=0, noise_sigma=0)
    motion = LineMotion(speed_px_s=30.0)
    with SimCamera(SMALL, motion, SceneRenderer(style)) as camera:
        camera.advance(2.0)
        rec = camera.record(0.2, tmp_path / "scene")
    truth = 50 + 30 * (2.0 + np.arange(12) / 60)
    capture = cv2.VideoCapture(str(rec.path))
    for expected_x in truth:
        gray = capture.read()[1][..., 0].astype(float)
        weights = np.clip(gray - 190, 0, None)  # only the dot is brighter than 190 in this clean style
        ys, xs = np.mgrid[0:240, 0:320]
        assert (weights * xs).sum() / weights.sum() == pytest.approx(expected_x, abs=0.1)
        assert (weights * ys).sum() / weights.sum() == pytest.approx(120.0, abs=0.1)


def test_default_renderer_is_the_scene_at_the_camera_size(tmp_path: Path) -> None:
    with SimCamera(SMALL, LineMotion()) as camera:
        rec = camera.record(0.05, tmp_path / "default")
        assert "SceneRenderer" in camera.describe()
    assert (rec.width, rec.height, rec.frames) == (320, 240, 3)


def test_scene_of_another_size_is_refused_at_construction() -> None:
    from labrig.drivers.sim.scene import SceneRenderer, SceneStyle

    with pytest.raises(CameraError, match="renderer draws 1280x720 frames but the camera is 320x240"):
        SimCamera(SMALL, LineMotion(), SceneRenderer(SceneStyle()))


def test_on_captured_runs_after_the_last_frame_while_the_file_is_committed(tmp_path: Path) -> None:
    seen: list[int] = []
    renderer = DiskRenderer()
    with SimCamera(SMALL, LineMotion(), renderer) as camera:
        camera.arm(0.2, tmp_path / "step")
        camera.trigger()
        recording = camera.finish(on_captured=lambda: seen.append(len(renderer.calls)))
    assert seen == [12]  # called once, with every frame in
    assert recording.path.is_file() and sha256_file(recording.path) == recording.sha256


def test_a_failing_on_captured_is_raised_once_the_commit_is_done(tmp_path: Path) -> None:
    import threading

    def foreign_change() -> None:
        raise RuntimeError("the generator changed during the recording")

    with SimCamera(SMALL, LineMotion(), DiskRenderer()) as camera:
        camera.arm(0.2, tmp_path / "step")
        camera.trigger()
        with pytest.raises(RuntimeError, match="generator changed"):
            camera.finish(on_captured=foreign_change)
        assert not [t for t in threading.enumerate() if t.name == "commit-alongside"]
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no half-written temporary file
        camera.fail_next("disk error")
        camera.arm(0.2, tmp_path / "again")
        camera.trigger()
        called = []
        with pytest.raises(CameraError, match="disk error"):
            camera.finish(on_captured=lambda: called.append(1))
        assert called == []  # a failed recording never reports a capture
