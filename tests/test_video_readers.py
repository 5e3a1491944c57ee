"""Video readers: containers, image sequences, Photron MRAW, timestamps, and the errors for bad files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from video_fixtures import FPS, render_frames, small_style, write_cih, write_photron

from labrig.analysis.video import VideoError, open_video
from labrig.drivers.sim.synthvideo import steady_poses, write_synthetic_video, write_timestamps_sidecar

POSES = steady_poses(20, FPS, 20.0, start_px=(120.0, 120.0))


def read_all(path: Path, fps: float | None = None) -> tuple[list[int], list[float], list[np.ndarray], object]:
    with open_video(path, fps=fps) as source:
        rows = list(source)
    return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows], source


@pytest.fixture(scope="module")
def truth_frames() -> list[np.ndarray]:
    return render_frames(POSES, small_style(noise_sigma=3))


@pytest.mark.parametrize("codec, suffix, lossless", [("raw", ".avi", True), ("FFV1", ".mkv", True),
                                                     ("MJPG", ".avi", False)])
def test_container_gives_gray_frames_with_index_timestamps(tmp_path: Path, truth_frames: list[np.ndarray],
                                                           codec: str, suffix: str, lossless: bool) -> None:
    path = write_synthetic_video(tmp_path / f"clip{suffix}", POSES, FPS, small_style(noise_sigma=3), codec)
    with open_video(path) as source:
        assert source.fps == pytest.approx(FPS)
        assert source.size == (320, 240)
        assert source.frame_count == len(POSES)
        rows = list(source)
    assert [r[0] for r in rows] == list(range(len(POSES)))
    assert [r[1] for r in rows] == pytest.approx(np.arange(len(POSES)) / FPS)
    for (_, _, frame), truth in zip(rows, truth_frames):
        assert frame.shape == (240, 320) and frame.dtype == np.uint8
        difference = np.abs(frame.astype(int) - truth.astype(int))
        assert (difference.max() == 0) if lossless else (difference.mean() < 3.0)


def test_fps_override_and_sidecar_timestamps(tmp_path: Path) -> None:
    path = write_synthetic_video(tmp_path / "clip.avi", POSES, FPS, small_style(), "raw")
    jittered = np.arange(len(POSES)) / FPS + np.r_[0.0, 0.004, 0.0, 0.003] .repeat(5)
    write_timestamps_sidecar(path, jittered)
    _, times, _, source = read_all(path)
    assert source.timestamps_from == "timestamps sidecar"
    assert times == pytest.approx(jittered)
    _, times, _, source = read_all(path, fps=30.0)
    assert source.fps == 30.0 and times == pytest.approx(np.arange(len(POSES)) / 30.0)


def test_short_sidecar_extends_with_frame_rate_and_warns(tmp_path: Path) -> None:
    path = write_synthetic_video(tmp_path / "clip.avi", POSES, FPS, small_style(), "raw")
    write_timestamps_sidecar(path, np.arange(10) / 50.0)
    _, times, _, source = read_all(path)
    assert times[9] == pytest.approx(9 / 50.0) and times[12] == pytest.approx(12 / 50.0)
    assert any("no row for frame 10" in w for w in source.warnings)


@pytest.mark.parametrize("content", ["frame,time\n0,0\n", "frame,t_s\n0,0.1\n1,0.05\n", "frame,t_s\n"])
def test_bad_sidecar_is_a_clear_error(tmp_path: Path, content: str) -> None:
    path = write_synthetic_video(tmp_path / "clip.avi", POSES[:3], FPS, small_style(), "raw")
    Path(f"{path}.timestamps.csv").write_text(content)
    with pytest.raises(VideoError, match="timestamps|frame,t_s"):
        open_video(path)


def test_png_sequence_reads_in_order_with_its_sidecar(tmp_path: Path, truth_frames: list[np.ndarray]) -> None:
    folder = write_synthetic_video(tmp_path / "seq", POSES, FPS, small_style(noise_sigma=3), "png-seq")
    indices, times, frames, source = read_all(folder)
    assert indices == list(range(len(POSES))) and source.timestamps_from == "timestamps sidecar"
    assert times == pytest.approx(np.arange(len(POSES)) / FPS)
    assert all(np.array_equal(a, b) for a, b in zip(frames, truth_frames))


def test_sequence_uses_natural_order_and_needs_a_rate(tmp_path: Path) -> None:
    folder = tmp_path / "export"
    folder.mkdir()
    for number in (1, 2, 10):  # plain sorting would put 10 before 2
        cv2.imwrite(str(folder / f"img{number}.tif"), np.full((16, 16), number * 10, np.uint16))
    with pytest.raises(VideoError, match="frame rate"):
        open_video(folder)
    _, times, frames, source = read_all(folder, fps=25.0)
    assert [int(f[0, 0]) for f in frames] == [10, 20, 100]
    assert source.bit_depth == 16 and frames[0].dtype == np.uint16
    assert times == pytest.approx([0.0, 0.04, 0.08])


def test_sequence_takes_the_rate_from_a_photron_header(tmp_path: Path) -> None:
    folder = write_synthetic_video(tmp_path / "seq", POSES[:4], FPS, small_style(), "tif-seq")
    Path(f"{folder}.timestamps.csv").unlink()
    write_cih(folder / "rec.cih", 320, 240, 4, 8, 125.0, file_format="TIFF")
    _, times, _, source = read_all(folder)
    assert source.fps == 125.0 and times[-1] == pytest.approx(3 / 125.0)


def test_damaged_image_in_sequence_says_how_many_were_good(tmp_path: Path) -> None:
    folder = write_synthetic_video(tmp_path / "seq", POSES[:6], FPS, small_style(), "png-seq")
    (folder / "frame_000003.png").write_bytes(b"not a png")
    seen = []
    with pytest.raises(VideoError, match="3 good frames"), open_video(folder) as source:
        for index, _, _ in source:
            seen.append(index)
    assert seen == [0, 1, 2]


@pytest.mark.parametrize("bits", [8, 12, 16])
@pytest.mark.parametrize("header", [".cih", ".cihx"])
def test_photron_mraw_values_round_trip(tmp_path: Path, bits: int, header: str) -> None:
    rng = np.random.default_rng(bits)
    top = {8: 256, 12: 4096, 16: 4096}[bits]
    frames = rng.integers(0, top, size=(5, 24, 32)).astype(np.uint16)
    path = write_photron(tmp_path, frames, bits, fps=500.0, header=header)
    for target in (path, path.with_suffix(".mraw")):
        indices, times, read, source = read_all(target)
        assert source.size == (32, 24) and source.frame_count == 5 and source.fps == 500.0
        assert indices == list(range(5)) and times == pytest.approx(np.arange(5) / 500.0)
        assert all(np.array_equal(a, b) for a, b in zip(read, frames))
        assert read[0].dtype == (np.uint8 if bits == 8 else np.uint16)


def test_photron_reader_agrees_with_pymraw_on_12_bit(tmp_path: Path) -> None:
    import pyMRAW

    frames = np.random.default_rng(0).integers(0, 4096, size=(3, 16, 20)).astype(np.uint16)
    path = write_photron(tmp_path, frames, 12, header=".cihx")
    expected, _ = pyMRAW.load_video(str(path))
    _, _, read, _ = read_all(path)
    assert np.array_equal(np.stack(read), expected)


def test_photron_16_bit_high_side_is_shifted_down(tmp_path: Path) -> None:
    values = np.random.default_rng(1).integers(0, 4096, size=(2, 8, 8)).astype(np.uint16)
    path = write_photron(tmp_path, values << 4, 16, effective_depth=12, side="Higher")
    _, _, read, source = read_all(path)
    assert source.bit_depth == 12 and np.array_equal(np.stack(read), values)


def test_truncated_mraw_keeps_complete_frames(tmp_path: Path) -> None:
    frames = np.arange(6 * 8 * 8, dtype=np.uint16).reshape(6, 8, 8) % 4096
    path = write_photron(tmp_path, frames, 12)
    mraw = path.with_suffix(".mraw")
    mraw.write_bytes(mraw.read_bytes()[: int(3.5 * 8 * 8 * 1.5)])
    seen = []
    with pytest.raises(VideoError, match="holds 3 complete frames of the 6") as caught, open_video(path) as source:
        for index, _, frame in source:
            seen.append(index)
            assert np.array_equal(frame, frames[index])
    assert seen == [0, 1, 2] and caught.value.good_frames == 3


def test_photron_header_problems_are_clear(tmp_path: Path) -> None:
    broken = tmp_path / "bad.cih"
    broken.write_text("Camera Type : SA3\nImage Width : 8\n\n")
    with pytest.raises(VideoError, match="lacks"):
        open_video(broken)
    lonely = write_cih(tmp_path / "lonely.cih", 8, 8, 2, 8, 60.0)
    with pytest.raises(VideoError, match="lonely.mraw is missing"):
        open_video(lonely)
    (tmp_path / "orphan.mraw").write_bytes(b"\0" * 64)
    with pytest.raises(VideoError, match="no .cihx/.cih header"):
        open_video(tmp_path / "orphan.mraw")


def test_truncated_container_reports_good_frames(tmp_path: Path) -> None:
    path = write_synthetic_video(tmp_path / "clip.avi", POSES, FPS, small_style(), "raw")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    seen = []
    with pytest.raises(VideoError, match=r"after \d+ good frames of 20") as caught, open_video(path) as source:
        for index, _, _ in source:
            seen.append(index)
    assert 0 < len(seen) < 20 and caught.value.good_frames == len(seen)


def test_unreadable_inputs_give_one_line_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.avi"
    text.write_text("this is not a video\n" * 50)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    image = tmp_path / "still.png"
    cv2.imwrite(str(image), np.zeros((8, 8), np.uint8))
    no_frames = tmp_path / "none.avi"
    writer = cv2.VideoWriter(str(no_frames), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (64, 48), False)
    writer.release()
    no_images = tmp_path / "nothing"
    no_images.mkdir()
    cases = [(text, "not a video"), (empty, "empty"), (image, "single image"),
             (tmp_path / "gone.avi", "does not exist"), (no_images, "no .tif/.tiff/.png")]
    for path, message in cases:
        with pytest.raises(VideoError, match=message) as caught:
            open_video(path)
        assert "\n" not in str(caught.value)
    with pytest.raises(VideoError, match="no frames"), open_video(no_frames) as source:
        list(source)


def test_a_container_can_be_iterated_twice(tmp_path: Path) -> None:
    path = write_synthetic_video(tmp_path / "clip.avi", POSES[:5], FPS, small_style(), "raw")
    with open_video(path) as source:
        first = [frame.copy() for _, _, frame in source]
        second = [frame for _, _, frame in source]
    assert len(first) == len(second) == 5 and all(np.array_equal(a, b) for a, b in zip(first, second))
