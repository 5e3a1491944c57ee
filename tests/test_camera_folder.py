"""FolderCamera: a thread plays the vendor software and drops recordings into a watched tmp folder."""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from labrig.drivers.camera import CameraError, CameraSettings, CameraWarning, FolderCamera
from labrig.drivers.camera.folder import read_photron_header
from labrig.drivers.camera.writer import read_timestamps_csv, sha256_file, sha256_listing

W, H, FPS, N = 64, 48, 60.0, 12
EXPECTED = CameraSettings(fps=FPS, width=W, height=H, codec="raw")
DURATION_S = N / FPS
FAST = {"timeout_s": 3.0, "stable_s": 0.15, "poll_s": 0.03}


def _cih_text(frames: int = N, width: int = W, height: int = H, fps: float = FPS, bit: int = 8) -> str:
    return (
        "#Camera Information Header\n"
        "Camera Type : FASTCAM SA3 model 120K-M1\n"
        f"Record Rate(fps) : {fps:g}\nShutter Speed(s) : 1/1000\n"
        f"Total Frame : {frames}\nOriginal Total Frame : {frames}\n"
        f"Image Width : {width}\nImage Height : {height}\n"
        f"Color Type : Mono\nColor Bit : {bit}\nFile Format : MRaw\n"
        "Partition Number: 1\n\n#Photron Fastcam Viewer Version Information:\nTotal Frame : 999\n"
    )


def _cihx_text(frames: int = N, bit: int = 16) -> str:
    return (
        '!!! This file can not be edited. !!!\nCIHX\n<?xml version="1.0" encoding="utf-8"?>\n'
        "<cih><fileInfo><date>2024/01/01</date></fileInfo>"
        f"<recordInfo><recordRate>{FPS:g}</recordRate><shutterSpeed>1000</shutterSpeed></recordInfo>"
        f"<frameInfo><totalFrame>{frames}</totalFrame><recordedFrame>{frames}</recordedFrame></frameInfo>"
        f"<imageDataInfo><resolution><width>{W}</width><height>{H}</height></resolution>"
        f"<colorInfo><type>Mono</type><bit>{bit}</bit></colorInfo></imageDataInfo></cih>\n"
    )


def _mraw_bytes(frames: int = N, bit: int = 8) -> bytes:
    rng = np.random.default_rng(5)
    dtype = np.uint8 if bit == 8 else np.uint16
    return rng.integers(0, 255, (frames, H, W)).astype(dtype).tobytes()


def _avi_bytes(tmp_path: Path, frames: int = N, size: tuple[int, int] = (W, H), fps: float = FPS) -> bytes:
    path = tmp_path / "prepared.avi"
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, 0, fps, size, [cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    for i in range(frames):
        writer.write(np.full((size[1], size[0]), i * 10, np.uint8))
    writer.release()
    data = path.read_bytes()
    path.unlink()
    return data


def _write_slowly(path: Path, data: bytes, chunks: int = 4, pause_s: float = 0.05) -> None:
    """Write like a viewer saving a big file: in pieces, with pauses in between."""
    step = -(-len(data) // chunks)
    with open(path, "wb") as handle:
        for start in range(0, len(data), step):
            handle.write(data[start : start + step])
            handle.flush()
            time.sleep(pause_s)


@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path]:
    watch, videos = tmp_path / "watch", tmp_path / "session" / "videos"
    watch.mkdir()
    return watch, videos


@pytest.fixture
def later() -> Iterator[Callable[[float, Callable[[], None]], None]]:
    """Run a callable on a thread after a delay; joins every thread at the end of the test."""
    threads: list[threading.Thread] = []

    def start(delay_s: float, action: Callable[[], None]) -> None:
        thread = threading.Thread(target=lambda: (time.sleep(delay_s), action()))
        thread.start()
        threads.append(thread)

    yield start
    for thread in threads:
        thread.join()


def test_avi_written_slowly_is_adopted_once_stable(tmp_path: Path, dirs: tuple[Path, Path], later) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path)
    later(0.1, lambda: _write_slowly(watch / "C001H001S0001.avi", data))
    with FolderCamera(watch, settings=EXPECTED, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "step_001")
    assert rec.path == videos / "step_001.avi" and rec.path.read_bytes() == data  # complete, not a partial copy
    assert rec.format == "video" and rec.clock == "nominal" and (rec.frames, rec.width, rec.height) == (N, W, H)
    assert rec.sha256 == hashlib.sha256(data).hexdigest()
    assert read_timestamps_csv(rec.timestamps_path) == pytest.approx(np.arange(N) / FPS)
    assert list(watch.iterdir()) == []  # moved out of the inbox
    assert sorted(p.name for p in videos.iterdir()) == ["step_001.avi", "step_001.avi.timestamps.csv"]


def test_cih_mraw_pair_is_adopted_under_one_stem(dirs: tuple[Path, Path], later) -> None:
    watch, videos = dirs
    raw = _mraw_bytes()

    def save() -> None:
        _write_slowly(watch / "shot.mraw", raw)
        (watch / "shot.cih").write_text(_cih_text())

    later(0.05, save)
    with FolderCamera(watch, settings=EXPECTED, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "step_002")
    assert rec.path == videos / "step_002.cih" and rec.format == "mraw" and rec.frames == N and rec.fps == FPS
    assert (videos / "step_002.mraw").read_bytes() == raw
    assert rec.sha256 == sha256_listing({"step_002.cih": rec.path, "step_002.mraw": videos / "step_002.mraw"})
    assert list(watch.iterdir()) == []


def test_pfv_style_subfolder_with_cihx_pair(dirs: tuple[Path, Path], later) -> None:
    watch, videos = dirs

    def save() -> None:
        folder = watch / "C001H001S0002"
        folder.mkdir()
        (folder / "C001H001S0002.cihx").write_text(_cihx_text())
        _write_slowly(folder / "C001H001S0002.mraw", _mraw_bytes(bit=16))

    later(0.05, save)
    with FolderCamera(watch, settings=EXPECTED, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "s3")
    assert rec.path == videos / "s3.cihx" and (videos / "s3.mraw").stat().st_size == N * W * H * 2
    assert list(watch.iterdir()) == []  # the emptied folder is removed too


def test_image_sequence_folder_becomes_a_frames_folder(dirs: tuple[Path, Path], later) -> None:
    watch, videos = dirs

    def save() -> None:
        folder = watch / "seq"
        folder.mkdir()
        for i in range(N):
            cv2.imwrite(str(folder / f"img_{i:04d}.png"), np.full((H, W), i, np.uint8))
            time.sleep(0.005)

    later(0.05, save)
    with FolderCamera(watch, settings=EXPECTED, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "s4")
    assert rec.path == videos / "s4.frames" and rec.format == "images" and rec.frames == N
    names = sorted(p.name for p in rec.path.iterdir())
    assert names == [f"img_{i:04d}.png" for i in range(N)]
    assert rec.sha256 == sha256_listing({n: rec.path / n for n in names})
    assert rec.timestamps_path == videos / "s4.frames.timestamps.csv"


def test_trigger_hook_runs_after_the_folder_is_noted(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    old = _avi_bytes(tmp_path, frames=3)
    (watch / "old.avi").write_bytes(old)  # already there: must not be taken
    prompts: list[str] = []
    data = _avi_bytes(tmp_path)

    def operator(prompt: str) -> None:
        prompts.append(prompt)
        (watch / "new.avi").write_bytes(data)

    with FolderCamera(watch, settings=EXPECTED, trigger=operator, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "s5")
    assert rec.path.read_bytes() == data and (watch / "old.avi").read_bytes() == old
    assert len(prompts) == 1 and "start recording now" in prompts[0] and str(watch) in prompts[0]


def test_copy_mode_leaves_the_original(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path)
    camera = FolderCamera(
        watch, settings=EXPECTED, adopt="copy", trigger=lambda _: (watch / "v.mkv").write_bytes(data), **FAST
    )
    with camera:
        rec = camera.record(DURATION_S, videos / "s6")
    assert (watch / "v.mkv").read_bytes() == data and rec.path == videos / "s6.mkv"
    assert rec.sha256 == sha256_file(watch / "v.mkv")
    assert "copy on adopt" in camera.describe() and str(watch) in camera.describe()


def test_timeout_names_the_folder_and_the_fix(dirs: tuple[Path, Path]) -> None:
    watch, videos = dirs
    camera = FolderCamera(watch, settings=EXPECTED, timeout_s=0.2, stable_s=0.05, poll_s=0.02)
    with camera:
        started = time.monotonic()
        with pytest.raises(
            CameraError, match=f"no new complete recording appeared in {watch} within 0.2 s.*camera software"
        ):
            camera.record(0.1, videos / "s7")
        assert 0.3 <= time.monotonic() - started < 10  # waited, then gave up (not forever)
    assert not videos.exists() or list(videos.iterdir()) == []


def test_incomplete_mraw_is_not_adopted(dirs: tuple[Path, Path]) -> None:
    watch, videos = dirs

    def half_saved(_: str) -> None:
        (watch / "a.cih").write_text(_cih_text())
        (watch / "a.mraw").write_bytes(_mraw_bytes()[: W * H * 5])

    with FolderCamera(
        watch, settings=EXPECTED, trigger=half_saved, timeout_s=0.3, stable_s=0.05, poll_s=0.02
    ) as camera:
        with pytest.raises(CameraError, match=r"a.mraw is incomplete \(15360 of 36864 bytes\)"):
            camera.record(0.1, videos / "s8")
    assert sorted(p.name for p in watch.iterdir()) == ["a.cih", "a.mraw"]


def test_wrong_resolution_is_refused_and_left_in_place(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path, size=(32, 24))
    camera = FolderCamera(watch, settings=EXPECTED, trigger=lambda _: (watch / "v.avi").write_bytes(data), **FAST)
    with camera, pytest.raises(CameraError, match="is 32x24, not the expected 64x48"):
        camera.record(DURATION_S, videos / "s9")
    assert (watch / "v.avi").read_bytes() == data


def test_wrong_fps_is_refused(dirs: tuple[Path, Path]) -> None:
    watch, videos = dirs

    def save(_: str) -> None:
        (watch / "a.mraw").write_bytes(_mraw_bytes())
        (watch / "a.cih").write_text(_cih_text(fps=1000))

    with FolderCamera(watch, settings=EXPECTED, trigger=save, **FAST) as camera:
        with pytest.raises(CameraError, match="at 1000 fps, not the expected 60"):
            camera.record(DURATION_S, videos / "s10")


def test_two_new_recordings_are_ambiguous(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path)

    def save(_: str) -> None:
        (watch / "a.avi").write_bytes(data)
        (watch / "b.avi").write_bytes(data)

    with FolderCamera(watch, settings=EXPECTED, trigger=save, **FAST) as camera:
        with pytest.raises(CameraError, match=r"several new recordings .*\(a.avi, b.avi\)"):
            camera.record(DURATION_S, videos / "s11")


def test_short_recording_warns(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path, frames=3)
    with FolderCamera(
        watch, settings=EXPECTED, trigger=lambda _: (watch / "v.avi").write_bytes(data), **FAST
    ) as camera:
        with pytest.warns(CameraWarning, match="covers 0.05 s of the 1 s"):
            rec = camera.record(1.0, videos / "s12")
    assert rec.frames == 3


def test_patterns_restrict_what_counts(dirs: tuple[Path, Path], tmp_path: Path) -> None:
    watch, videos = dirs
    data = _avi_bytes(tmp_path)

    def save(_: str) -> None:
        (watch / "ignored.AVI").write_bytes(data)
        (watch / "taken.mkv").write_bytes(data)

    with FolderCamera(watch, patterns=("*.mkv",), settings=EXPECTED, trigger=save, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "s13")
    assert rec.path.name == "s13.mkv" and (watch / "ignored.AVI").exists()


def test_missing_watch_folder_and_bad_options(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="does not exist — create it"):
        FolderCamera(tmp_path / "nope").open()
    with pytest.raises(CameraError, match="adopt mode"):
        FolderCamera(tmp_path, adopt="link")  # type: ignore[arg-type]


def test_header_parsers(tmp_path: Path) -> None:
    cih, cihx = tmp_path / "a.cih", tmp_path / "b.cihx"
    cih.write_text(_cih_text(frames=7, bit=12))
    cihx.write_text(_cihx_text(frames=9))
    a, b = read_photron_header(cih), read_photron_header(cihx)
    assert (a.frames, a.fps, a.width, a.height, a.color_bit) == (7, FPS, W, H, 12)  # stops at the blank line
    assert a.mraw_bytes == 7 * W * H * 12 // 8
    assert (b.frames, b.color_bit) == (9, 16)
    cih.write_text("#Camera Information Header\nImage Width : 64\n")
    with pytest.raises(CameraError, match="cannot read Photron header"):
        read_photron_header(cih)


def test_new_pair_saved_into_an_existing_folder_is_found_and_the_old_one_kept(dirs: tuple[Path, Path]) -> None:
    watch, videos = dirs
    folder = watch / "PFV_saves"
    folder.mkdir()
    (folder / "old.mraw").write_bytes(_mraw_bytes())
    (folder / "old.cih").write_text(_cih_text())
    new_raw = _mraw_bytes(frames=N)[::-1]

    def save(_: str) -> None:
        (folder / "new.mraw").write_bytes(new_raw)
        (folder / "new.cih").write_text(_cih_text())

    with FolderCamera(watch, settings=EXPECTED, trigger=save, **FAST) as camera:
        rec = camera.record(DURATION_S, videos / "s14")
    assert (videos / "s14.mraw").read_bytes() == new_raw and rec.path.name == "s14.cih"
    assert sorted(p.name for p in folder.iterdir()) == ["old.cih", "old.mraw"]


def test_failed_adoption_puts_the_files_back(dirs: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    watch, videos = dirs
    raw = _mraw_bytes()

    def save(_: str) -> None:
        (watch / "a.mraw").write_bytes(raw)
        (watch / "a.cih").write_text(_cih_text())

    def disk_full(*_: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("labrig.drivers.camera.folder.write_timestamps_csv", disk_full)
    with FolderCamera(watch, settings=EXPECTED, trigger=save, **FAST) as camera:
        with pytest.raises(CameraError, match="cannot adopt .*No space left on device.*free disk space"):
            camera.record(DURATION_S, videos / "s15")
    assert (watch / "a.mraw").read_bytes() == raw and (watch / "a.cih").is_file()
    assert list(videos.iterdir()) == []
