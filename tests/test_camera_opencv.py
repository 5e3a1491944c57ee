"""OpenCVCamera without hardware: a video file as the source, bad sources, and stand-in live devices."""

from __future__ import annotations

import threading
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from labrig.drivers.camera import CameraError, CameraSettings, CameraWarning, OpenCVCamera
from labrig.drivers.camera.writer import read_timestamps_csv, sha256_file

SETTINGS = CameraSettings(fps=60, width=320, height=240, codec="FFV1")


@pytest.fixture(scope="module")
def source_video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    """A 40-frame 320×240 60 fps lossless clip whose frames are known."""
    path = tmp_path_factory.mktemp("src") / "clip.mkv"
    rng = np.random.default_rng(3)
    frames = [cv2.cvtColor(rng.integers(0, 256, (240, 320), dtype=np.uint8), cv2.COLOR_GRAY2BGR) for _ in range(40)]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 60.0, (320, 240))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path, frames


def test_file_source_is_read_back_and_recorded_losslessly(
    tmp_path: Path, source_video: tuple[Path, list[np.ndarray]]
) -> None:
    path, frames = source_video
    with OpenCVCamera(str(path), SETTINGS) as camera:
        assert camera.settings == SETTINGS
        assert str(path) in camera.describe() and "320x240 @ 60 fps" in camera.describe()
        before = time.monotonic()
        rec = camera.record(0.5, tmp_path / "step")
    assert rec.frames == 30 and rec.path == tmp_path / "step.mkv" and rec.clock == "monotonic"
    assert before <= rec.started_at_s <= time.monotonic()
    assert rec.timestamps_s[0] == 0.0 and np.all(np.diff(rec.timestamps_s) >= 0)
    assert read_timestamps_csv(rec.timestamps_path) == pytest.approx(rec.timestamps_s, abs=1e-9)
    assert rec.sha256 == sha256_file(rec.path)
    capture = cv2.VideoCapture(str(rec.path))
    for expected in frames[:30]:
        ok, got = capture.read()
        assert ok and np.array_equal(got, expected)
    assert not camera.is_open


def test_unopenable_sources_fail_with_a_fix(tmp_path: Path) -> None:
    for source in (str(tmp_path / "missing.avi"), 99):
        with pytest.raises(CameraError, match="cannot open camera .* check it is plugged in"):
            OpenCVCamera(source, SETTINGS).open()


def test_size_the_source_cannot_do_is_refused(source_video: tuple[Path, list[np.ndarray]]) -> None:
    with pytest.raises(CameraError, match="gives 320x240 frames, not the requested 1280x720"):
        OpenCVCamera(str(source_video[0]), CameraSettings(fps=60, width=1280, height=720)).open()


def test_fps_close_to_the_request_warns_and_far_from_it_fails(source_video: tuple[Path, list[np.ndarray]]) -> None:
    near = SETTINGS.model_copy(update={"fps": 59.5})
    camera = OpenCVCamera(str(source_video[0]), near)
    with pytest.warns(CameraWarning, match="runs at 60 fps instead of 59.5"):
        camera.open()
    assert camera.settings.fps == 60.0
    camera.close()
    with pytest.raises(CameraError, match="runs at 60 fps, not the requested 30"):
        OpenCVCamera(str(source_video[0]), SETTINGS.model_copy(update={"fps": 30})).open()


def test_source_that_runs_out_fails_and_leaves_no_file(
    tmp_path: Path, source_video: tuple[Path, list[np.ndarray]]
) -> None:
    with OpenCVCamera(str(source_video[0]), SETTINGS) as camera:
        with pytest.raises(CameraError, match="stopped delivering frames after 40 of 120"):
            camera.record(2.0, tmp_path / "long")
    assert list(tmp_path.iterdir()) == []


class FakeDevice:
    """Stand-in for a live VideoCapture: accepts or clamps settings, paces frames, can stall or stop."""

    def __init__(
        self,
        *,
        size: tuple[int, int] = (320, 240),
        max_size: tuple[int, int] | None = None,
        fps: float = 60.0,
        reports_fps: bool = True,
        period_s: float = 0.0,
        frames_before_stop: int | None = None,
        stall: threading.Event | None = None,
        delivered_size: tuple[int, int] | None = None,
        resize_after: int | None = None,
        fail_with: Exception | None = None,
    ) -> None:
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: size[0], cv2.CAP_PROP_FRAME_HEIGHT: size[1], cv2.CAP_PROP_FPS: fps}
        self.max_size = max_size
        self.reports_fps = reports_fps
        self.period_s = period_s
        self.frames_left = frames_before_stop
        self.stall = stall
        self.delivered_size = delivered_size
        self.resize_after = resize_after
        self.fail_with = fail_with
        self.set_calls: list[int] = []
        self.grabs = 0
        self.released = False

    def isOpened(self) -> bool:  # noqa: N802
        return True

    def set(self, prop_id: int, value: float) -> bool:
        self.set_calls.append(prop_id)
        if prop_id == cv2.CAP_PROP_FOURCC:
            return True
        if self.max_size and prop_id in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            limit = self.max_size[0] if prop_id == cv2.CAP_PROP_FRAME_WIDTH else self.max_size[1]
            value = min(value, limit)
        self.props[prop_id] = value
        return True

    def get(self, prop_id: int) -> float:
        if prop_id == cv2.CAP_PROP_FPS and not self.reports_fps:
            return 0.0
        return float(self.props.get(prop_id, 0.0))

    def grab(self) -> bool:
        if self.fail_with is not None and self.grabs >= 1:
            raise self.fail_with
        if self.stall is not None and self.grabs >= 1:
            self.stall.wait()
        if self.frames_left is not None:
            if self.frames_left <= 0:
                return False
            self.frames_left -= 1
        time.sleep(self.period_s)
        self.grabs += 1
        return True

    def retrieve(self) -> tuple[bool, np.ndarray]:
        if self.resize_after is not None and self.grabs > self.resize_after:
            return True, np.zeros((10, 10, 3), np.uint8)
        w, h = self.delivered_size or (
            int(self.props[cv2.CAP_PROP_FRAME_WIDTH]),
            int(self.props[cv2.CAP_PROP_FRAME_HEIGHT]),
        )
        return True, np.full((h, w, 3), self.grabs % 256, np.uint8)

    def release(self) -> None:
        self.released = True

    def getBackendName(self) -> str:  # noqa: N802
        return "FAKE"


def _camera(device: FakeDevice, settings: CameraSettings = SETTINGS, **kwargs: object) -> OpenCVCamera:
    return OpenCVCamera(0, settings, capture_factory=lambda source, api: device, **kwargs)  # type: ignore[arg-type]


def test_live_device_gets_fourcc_before_size_and_records_paced_frames(tmp_path: Path) -> None:
    device = FakeDevice(size=(640, 480), period_s=1 / 60)
    with _camera(device, SETTINGS.model_copy(update={"codec": "MJPG"}), min_rate_fraction=0.3) as camera:
        assert device.set_calls[:3] == [cv2.CAP_PROP_FOURCC, cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT]
        assert "FAKE" in camera.describe()
        rec = camera.record(0.25, tmp_path / "live")
    assert rec.frames == 15 and rec.path.suffix == ".avi"
    assert np.median(np.diff(rec.timestamps_s)) == pytest.approx(1 / 60, rel=0.5)
    assert device.released


def test_device_that_clamps_the_size_is_refused() -> None:
    device = FakeDevice(max_size=(160, 120))
    with pytest.raises(CameraError, match="gives 160x120 frames"):
        _camera(device).open()
    assert device.released


def test_device_that_lies_about_its_frame_size_is_refused() -> None:
    with pytest.raises(CameraError, match="delivers 640x480 frames"):
        _camera(FakeDevice(delivered_size=(640, 480))).open()


def test_device_without_fps_report_warns_and_uses_the_request() -> None:
    camera = _camera(FakeDevice(reports_fps=False))
    with pytest.warns(CameraWarning, match="does not report its frame rate"):
        camera.open()
    assert camera.settings.fps == 60.0
    camera.close()


def test_device_far_slower_than_it_claims_fails_the_recording(tmp_path: Path) -> None:
    with _camera(FakeDevice(period_s=0.06)) as camera:  # at most 16.7 fps delivered, 60 claimed
        with pytest.raises(CameraError, match=r"delivered 1?\d\.\d fps although it reports 60"):
            camera.record(0.2, tmp_path / "slow")
    assert list(tmp_path.iterdir()) == []


def test_device_that_stops_or_stalls_fails_with_a_clear_message(tmp_path: Path) -> None:
    with _camera(FakeDevice(frames_before_stop=6)) as camera:
        with pytest.raises(CameraError, match="stopped delivering frames after"):
            camera.record(0.5, tmp_path / "stop")
    stall = threading.Event()
    try:
        with _camera(FakeDevice(stall=stall), frame_timeout_s=0.3) as camera:
            with pytest.raises(CameraError, match=r"stopped delivering frames \(none for 0.3 s"):
                camera.record(0.5, tmp_path / "stall")
            stall.set()
    finally:
        stall.set()
    assert list(tmp_path.iterdir()) == []


def test_write_failure_mid_recording_stops_the_grabber_and_leaves_no_file(tmp_path: Path) -> None:
    device = FakeDevice(resize_after=5)
    with _camera(device) as camera:
        with pytest.raises(CameraError, match="does not match the camera's 320x240"):
            camera.record(0.5, tmp_path / "resized")
        grabs_after_failure = device.grabs
        time.sleep(0.1)
        assert device.grabs == grabs_after_failure  # the grabber thread has stopped
        device.resize_after = None
        assert camera.record(0.1, tmp_path / "again").frames == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.mkv", "again.mkv.timestamps.csv"]


def test_backend_exception_while_grabbing_becomes_a_one_line_camera_error(tmp_path: Path) -> None:
    failure = cv2.error("OpenCV(5.1.0) cap_v4l.cpp:1: error: (-2:Unspecified error)\n> select() timeout\n")
    with _camera(FakeDevice(fail_with=failure)) as camera:
        with pytest.raises(CameraError, match="failed while grabbing") as excinfo:
            camera.record(0.1, tmp_path / "boom")
    assert "\n" not in str(excinfo.value) and "select() timeout" in str(excinfo.value)
    assert list(tmp_path.iterdir()) == []


def test_digit_string_source_means_a_device_index() -> None:
    assert OpenCVCamera("2", SETTINGS).source == 2
    assert OpenCVCamera("rtsp://cam/stream", SETTINGS).source == "rtsp://cam/stream"
    with pytest.raises(CameraError, match="four characters"):
        OpenCVCamera(0, SETTINGS, capture_fourcc="MJPEG")


def test_no_warning_when_everything_matches(source_video: tuple[Path, list[np.ndarray]]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", CameraWarning)
        with OpenCVCamera(str(source_video[0]), SETTINGS):
            pass
