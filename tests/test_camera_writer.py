"""Atomic video writing, the timestamps sidecar and the hashes shared by every camera."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from labrig.drivers.camera.base import CameraError, CameraSettings, Recording
from labrig.drivers.camera.writer import (
    VideoFileWriter,
    read_timestamps_csv,
    sha256_file,
    sha256_listing,
    timestamps_path_for,
    with_suffix_appended,
    write_timestamps_csv,
)

SMALL = CameraSettings(fps=30, width=64, height=48, codec="FFV1")


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(n)]


def test_commit_places_video_and_sidecar_with_relative_times(tmp_path: Path) -> None:
    frames = _frames(5)
    with VideoFileWriter(tmp_path / "step.10.5kHz", SMALL, clock="virtual") as writer:
        for i, frame in enumerate(frames):
            writer.write(frame, 100.0 + i / 30)
        rec = writer.commit()
    assert rec.path == tmp_path / "step.10.5kHz.mkv"  # dots inside the stem survive
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step.10.5kHz.mkv", "step.10.5kHz.mkv.timestamps.csv"]
    assert rec.started_at_s == pytest.approx(100.0)
    assert rec.timestamps_s == pytest.approx([i / 30 for i in range(5)], abs=1e-9)
    assert read_timestamps_csv(rec.timestamps_path) == pytest.approx(rec.timestamps_s, abs=1e-9)
    assert rec.sha256 == hashlib.sha256(rec.path.read_bytes()).hexdigest()
    capture = cv2.VideoCapture(str(rec.path))
    decoded = [capture.read()[1] for _ in range(5)]
    assert all(np.array_equal(d[..., 0], f) for d, f in zip(decoded, frames, strict=True))  # FFV1 is lossless


def test_exception_inside_block_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with VideoFileWriter(tmp_path / "step", SMALL, clock="virtual") as writer:
            writer.write(_frames(1)[0], 0.0)
            raise RuntimeError("camera unplugged")
    assert list(tmp_path.iterdir()) == []


def test_wrong_frame_shape_or_type_is_a_camera_error(tmp_path: Path) -> None:
    with VideoFileWriter(tmp_path / "step", SMALL, clock="virtual") as writer:
        with pytest.raises(CameraError, match="does not match the camera's 64x48"):
            writer.write(np.zeros((10, 10), np.uint8), 0.0)
        with pytest.raises(CameraError, match="uint8"):
            writer.write(np.zeros((48, 64), np.float32), 0.0)
    assert list(tmp_path.iterdir()) == []


def test_existing_recording_is_never_overwritten(tmp_path: Path) -> None:
    (tmp_path / "step.mkv").write_bytes(b"precious")
    with pytest.raises(CameraError, match="never overwritten"):
        VideoFileWriter(tmp_path / "step", SMALL, clock="virtual")
    assert (tmp_path / "step.mkv").read_bytes() == b"precious"


def test_commit_without_frames_fails_cleanly(tmp_path: Path) -> None:
    with VideoFileWriter(tmp_path / "step", SMALL, clock="virtual") as writer:
        with pytest.raises(CameraError, match="no frames"):
            writer.commit()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("codec", "suffix"), [("MJPG", ".avi"), ("FFV1", ".mkv"), ("raw", ".avi")])
def test_each_codec_writes_a_readable_video_in_colour_too(tmp_path: Path, codec: str, suffix: str) -> None:
    settings = CameraSettings(fps=30, width=64, height=48, codec=codec)
    with VideoFileWriter(tmp_path / "c", settings, clock="monotonic") as writer:
        for frame in _frames(3):
            writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR), 0.0)
        rec = writer.commit()
    assert rec.path.suffix == suffix and rec.format == codec
    capture = cv2.VideoCapture(str(rec.path))
    assert capture.get(cv2.CAP_PROP_FRAME_WIDTH) == 64 and capture.read()[0]


def test_timestamps_csv_round_trip_and_validation(tmp_path: Path) -> None:
    path = tmp_path / "v.avi.timestamps.csv"
    write_timestamps_csv(path, [0.0, 0.0166, 0.0333])
    assert path.read_text().splitlines()[0] == "frame,t_s"
    assert read_timestamps_csv(path) == pytest.approx([0.0, 0.0166, 0.0333])
    path.write_text("a,b\n0,1\n")
    with pytest.raises(CameraError, match="not a timestamps sidecar"):
        read_timestamps_csv(path)
    path.write_text("frame,t_s\n0,0\n2,0.1\n")
    with pytest.raises(CameraError, match="missing or unordered"):
        read_timestamps_csv(path)


def test_sha256_listing_matches_sha256sum_output(tmp_path: Path) -> None:
    (tmp_path / "b.mraw").write_bytes(b"pixels")
    (tmp_path / "a.cih").write_bytes(b"header")
    expected_lines = "".join(
        f"{hashlib.sha256(data).hexdigest()}  {name}\n" for name, data in [("a.cih", b"header"), ("b.mraw", b"pixels")]
    )
    files = {"b.mraw": tmp_path / "b.mraw", "a.cih": tmp_path / "a.cih"}
    assert sha256_listing(files) == hashlib.sha256(expected_lines.encode()).hexdigest()
    assert sha256_file(tmp_path / "a.cih") == hashlib.sha256(b"header").hexdigest()


def test_path_helpers() -> None:
    assert with_suffix_appended(Path("v/step_1.5"), ".avi") == Path("v/step_1.5.avi")
    assert timestamps_path_for(Path("v/s.mkv")) == Path("v/s.mkv.timestamps.csv")


def test_recording_rejects_bad_hash() -> None:
    with pytest.raises(ValueError):
        Recording(
            path=Path("x.avi"),
            timestamps_path=Path("x.avi.timestamps.csv"),
            frames=1,
            fps=60,
            width=1,
            height=1,
            format="MJPG",
            clock="virtual",
            started_at_s=0.0,
            timestamps_s=[0.0],
            sha256="not-a-hash",
        )
