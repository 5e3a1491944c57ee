"""Shared recording output: atomic video writing, the `frame,t_s` timestamps sidecar, and file hashes.

Every file is written under a hidden temporary name in the destination folder, fsynced, and renamed
into place last, so a crash or error never leaves a half-written file under a final name. The sidecar
is renamed before the video, so a video under its final name always has its timestamps beside it.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Self, TypeVar

import cv2
import numpy as np

from labrig.drivers.camera.base import CameraError, CameraSettings, ClockKind, Codec, FrameCallback, Recording

SUFFIX_FOR_CODEC: dict[Codec, str] = {"MJPG": ".avi", "FFV1": ".mkv", "raw": ".avi"}
FOURCC_FOR_CODEC: dict[Codec, int] = {
    "MJPG": cv2.VideoWriter.fourcc(*"MJPG"),
    "FFV1": cv2.VideoWriter.fourcc(*"FFV1"),
    "raw": 0,  # fourcc 0 with the FFMPEG backend = uncompressed rawvideo in AVI
}
R = TypeVar("R")
TIMESTAMPS_SUFFIX = ".timestamps.csv"
TIMESTAMPS_HEADER = "frame,t_s"
_HASH_CHUNK = 1 << 20


def with_suffix_appended(stem: Path, suffix: str) -> Path:
    """`stem` with `suffix` appended verbatim (Path.with_suffix would eat dots inside the stem)."""
    return stem.parent / (stem.name + suffix)


def partial_path(final: Path) -> Path:
    """A fresh, unpredictable hidden name beside `final` (so no link can be planted there in advance),
    keeping its suffix so FFmpeg picks the same container."""
    return final.parent / f".{final.name}.{secrets.token_hex(8)}.partial{final.suffix}"


def timestamps_path_for(recording_path: Path) -> Path:
    """Where the timestamps sidecar of a recording lives: `<recording path>.timestamps.csv`."""
    return with_suffix_appended(recording_path, TIMESTAMPS_SUFFIX)


def ensure_not_taken(final: Path) -> None:
    """Refuse to replace an existing recording: raw data is never overwritten."""
    if final.exists():
        raise CameraError(
            f"recording {final} already exists",
            "recordings are never overwritten; choose another destination name or move the old file away",
        )


def fsync_path(path: Path) -> None:
    """Flush a file's or folder's data to disk (folders: so a rename inside it survives a crash)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of one file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def sha256_listing(files: Mapping[str, Path]) -> str:
    """One SHA-256 for several files: the hash of `<sha256>  <name>` lines sorted by name.

    Those lines are what `sha256sum` prints, so `sha256sum <names in sorted order> | sha256sum`, run
    where the names are relative to, reproduces it.
    """
    listing = "".join(f"{sha256_file(files[name])}  {name}\n" for name in sorted(files))
    return hashlib.sha256(listing.encode()).hexdigest()


def write_timestamps_csv(path: Path, timestamps_s: Sequence[float] | np.ndarray) -> None:
    """Write the `frame,t_s` sidecar atomically (temp name, fsync, rename)."""
    lines = [TIMESTAMPS_HEADER] + [f"{i},{float(t):.9f}" for i, t in enumerate(timestamps_s)]
    write_text_atomically(path, "\n".join(lines) + "\n", "timestamps")


def write_text_atomically(path: Path, text: str, what: str) -> None:
    """Write a small text sidecar under a temporary name, fsync it, and rename it into place."""
    temp = partial_path(path)
    try:
        with open(temp, "x", encoding="ascii", newline="\n") as handle:  # exclusive: never through a link
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, path)
    except OSError as err:
        temp.unlink(missing_ok=True)
        raise CameraError(
            f"cannot write {what} {path} ({err.strerror})", "check free disk space and permissions"
        ) from err


def run_alongside(work: Callable[[], R], here: Callable[[], None]) -> R:
    """Run `work` on a thread while `here` runs on this one; return `work`'s result.

    The thread is always joined before this returns or raises (a Ctrl-C meanwhile is raised after it), so
    nobody cleans up files the thread is still writing. `here`'s exception wins over `work`'s.
    """
    outcome: dict[str, object] = {}

    def target() -> None:
        try:
            outcome["result"] = work()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller below
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="commit-alongside", daemon=True)
    thread.start()
    raised: BaseException | None = None
    try:
        here()
    except BaseException as exc:  # noqa: BLE001 - re-raised once the thread is done
        raised = exc
    while thread.is_alive():
        try:
            thread.join()
        except BaseException as exc:  # noqa: BLE001 - e.g. Ctrl-C while joining: raise it afterwards
            raised = raised or exc
    if raised is not None:
        raise raised
    if "error" in outcome:
        raise outcome["error"]  # type: ignore[misc]
    return outcome["result"]  # type: ignore[return-value]


class WriteBehind:
    """Flushes a file that another library is writing to disk every `interval_s`, on a thread of its own.

    The fsync that makes a recording durable then finds only the last fraction of a second unwritten, so
    finishing a step does not wait for the whole video to reach the disk (fdatasync releases the GIL).
    """

    def __init__(self, path: Path, interval_s: float = 0.1) -> None:
        self._fd = os.open(path, os.O_RDONLY)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(interval_s,), name="video-write-behind", daemon=True)
        self._thread.start()

    def _run(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            try:
                os.fdatasync(self._fd)
            except OSError:
                return  # the final fsync reports the error

    def stop(self) -> None:
        """End the flushing and close the descriptor (the caller's own fsync follows)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join()
        os.close(self._fd)


class _Sidecars:
    """Extra per-frame tables a backend stores beside the recording (e.g. frame counters), placed with it."""

    path: Path
    _extra: list[tuple[str, str]]

    def add_sidecar(self, suffix: str, text: str) -> None:
        """Store `text` as `<recording path><suffix>` when the recording is committed."""
        self._extra.append((suffix, text))

    def _place_sidecars(self, times_s: np.ndarray) -> list[Path]:
        """Write the timestamps sidecar and the extra ones; returns what was written (to undo on failure)."""
        written = [timestamps_path_for(self.path)]
        write_timestamps_csv(written[0], times_s)
        for suffix, text in self._extra:
            written.append(with_suffix_appended(self.path, suffix))
            write_text_atomically(written[-1], text, f"{suffix} sidecar")
        return written


def read_timestamps_csv(path: Path) -> np.ndarray:
    """Read a `frame,t_s` sidecar back as a float array indexed by frame."""
    with open(path, encoding="ascii") as handle:
        header = handle.readline().strip()
        if header != TIMESTAMPS_HEADER:
            raise CameraError(
                f"{path} is not a timestamps sidecar (header {header!r})", f"expected '{TIMESTAMPS_HEADER}'"
            )
        rows = [line.split(",") for line in handle if line.strip()]
    frames = [int(frame) for frame, _ in rows]
    if frames != list(range(len(rows))):
        raise CameraError(f"{path} has missing or unordered frame numbers", "regenerate it from the recording")
    return np.array([float(t) for _, t in rows], dtype=float)


class VideoFileWriter(_Sidecars):
    """Writes frames (uint8 gray HxW or BGR HxWx3) with their camera-clock times to one video file.

    Use as a context manager: `commit()` finalises and returns the Recording; leaving the block
    without committing (an exception) deletes the temporary file.
    """

    def __init__(self, dest_stem: Path, settings: CameraSettings, clock: ClockKind,
                 on_frame: FrameCallback | None = None) -> None:
        self.settings = settings
        self._on_frame = on_frame
        self._extra = []
        self.clock: ClockKind = clock
        self.path = with_suffix_appended(Path(dest_stem), SUFFIX_FOR_CODEC[settings.codec])
        self._temp = partial_path(self.path)
        ensure_not_taken(self.path)
        self._writer: cv2.VideoWriter | None = None
        self._flusher: WriteBehind | None = None
        self._is_color: bool | None = None
        self._times_s: list[float] = []
        self._finished = False

    @property
    def frames_written(self) -> int:
        """How many frames were accepted so far."""
        return len(self._times_s)

    def write(self, frame: np.ndarray, t_s: float) -> None:
        """Append one frame taken at camera-clock time `t_s`."""
        if self._finished:
            raise CameraError(f"writer for {self.path} is already closed", "start a new recording")
        is_color = self._check_frame(frame)
        if self._writer is None:
            self._open_writer(is_color)
        elif is_color != self._is_color:
            raise CameraError(
                f"frame {self.frames_written} switched between gray and colour",
                "the camera must deliver one pixel format",
            )
        assert self._writer is not None
        self._writer.write(np.ascontiguousarray(frame))
        self._times_s.append(float(t_s))
        if self._on_frame is not None:
            self._on_frame(len(self._times_s) - 1, frame, float(t_s))

    def commit(self, alongside: Callable[[], None] | None = None) -> Recording:
        """Close the file, fsync it, write the sidecar, rename both into place and describe the result.

        `alongside` (e.g. switching the drive off once the last frame is in) runs on this thread while the
        files are committed on another, so neither waits for the other.
        """
        if alongside is None:
            return self._commit()
        return run_alongside(self._commit, alongside)

    def _commit(self) -> Recording:
        if self._writer is None:
            raise CameraError(f"no frames were written to {self.path}", "check that the camera delivers frames")
        self._writer.release()
        self._writer = None
        self._stop_flushing()
        self._finished = True
        sidecar = timestamps_path_for(self.path)
        sidecars: list[Path] = []
        try:
            if not self._temp.is_file() or self._temp.stat().st_size == 0:
                raise CameraError(
                    f"video {self.path} came out empty",
                    f"check free disk space and that FFmpeg supports {self.settings.codec}",
                )
            fsync_path(self._temp)
            sha256 = sha256_file(self._temp)
            times = np.asarray(self._times_s)
            relative = times - times[0]
            ensure_not_taken(self.path)
            sidecars = self._place_sidecars(relative)
            os.replace(self._temp, self.path)
            sidecars = []  # the sidecars now belong to a placed video
            fsync_path(self.path.parent)
        except BaseException as err:
            self._temp.unlink(missing_ok=True)
            for written in sidecars:
                written.unlink(missing_ok=True)
            if isinstance(err, OSError):
                raise CameraError(
                    f"cannot finish video {self.path} ({err.strerror})", "check free disk space and permissions"
                ) from err
            raise
        return Recording(
            path=self.path,
            timestamps_path=sidecar,
            frames=len(times),
            fps=self.settings.fps,
            width=self.settings.width,
            height=self.settings.height,
            format=self.settings.codec,
            clock=self.clock,
            started_at_s=float(times[0]),
            timestamps_s=relative.tolist(),
            sha256=sha256,
        )

    def abort(self) -> None:
        """Drop the recording: release the encoder and delete the temporary file."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._stop_flushing()
        self._finished = True
        self._temp.unlink(missing_ok=True)

    def _stop_flushing(self) -> None:
        if self._flusher is not None:
            self._flusher.stop()
            self._flusher = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None or not self._finished:
            self.abort()

    def _check_frame(self, frame: np.ndarray) -> bool:
        expected = (self.settings.height, self.settings.width)
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
            kind = getattr(frame, "dtype", type(frame).__name__)
            raise CameraError(f"frame of type {kind} cannot be written", "frames must be uint8 arrays")
        if frame.shape[:2] != expected or frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] != 3):
            raise CameraError(
                f"frame of shape {frame.shape} does not match the camera's "
                f"{self.settings.width}x{self.settings.height}",
                "make the frame source and the camera settings agree",
            )
        return frame.ndim == 3

    def _open_writer(self, is_color: bool) -> None:
        size = (self.settings.width, self.settings.height)
        params = [cv2.VIDEOWRITER_PROP_IS_COLOR, int(is_color)]
        writer = cv2.VideoWriter(
            str(self._temp), cv2.CAP_FFMPEG, FOURCC_FOR_CODEC[self.settings.codec], self.settings.fps, size, params
        )
        if not writer.isOpened():
            self._temp.unlink(missing_ok=True)
            raise CameraError(
                f"cannot open a {self.settings.codec} video writer for {self.path}",
                "check the folder is writable and that OpenCV was built with FFmpeg",
            )
        self._writer = writer
        self._is_color = is_color
        self._flusher = WriteBehind(self._temp)


IMAGE_FOLDER_SUFFIX = ".frames"


class ImageSequenceWriter(_Sidecars):
    """Writes gray frames (uint8, or uint16 for 10-16 bit data the video codecs cannot hold) as numbered PNGs.

    The frames go into a hidden folder that is renamed to `<stem>.frames` on `commit()`, after its files,
    the folder and the sidecars are fsynced; leaving the block without committing deletes the folder.
    """

    def __init__(self, dest_stem: Path, settings: CameraSettings, clock: ClockKind,
                 on_frame: FrameCallback | None = None) -> None:
        self.settings = settings
        self.clock: ClockKind = clock
        self._on_frame = on_frame
        self.path = with_suffix_appended(Path(dest_stem), IMAGE_FOLDER_SUFFIX)
        ensure_not_taken(self.path)
        self._temp = self.path.parent / f".{self.path.name}.partial"
        shutil.rmtree(self._temp, ignore_errors=True)  # left by a crash: never a final name
        self._temp.mkdir(parents=True)
        self._times_s: list[float] = []
        self._extra = []
        self._finished = False

    def write(self, frame: np.ndarray, t_s: float) -> None:
        """Append one frame taken at camera-clock time `t_s`."""
        expected = (self.settings.height, self.settings.width)
        if not isinstance(frame, np.ndarray) or frame.dtype not in (np.uint8, np.uint16) or frame.shape != expected:
            raise CameraError(f"frame {getattr(frame, 'shape', '?')} {getattr(frame, 'dtype', type(frame))} "
                              f"is not a {self.settings.width}x{self.settings.height} uint8/uint16 gray frame",
                              "make the frame source and the camera settings agree")
        name = self._temp / f"frame_{len(self._times_s):06d}.png"
        if not cv2.imwrite(str(name), frame, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise CameraError(f"cannot write frame {name}", "check free disk space and permissions")
        self._times_s.append(float(t_s))
        if self._on_frame is not None:
            self._on_frame(len(self._times_s) - 1, frame, float(t_s))

    def commit(self) -> Recording:
        """Fsync the frames, write the sidecars, rename the folder into place and describe the result."""
        if not self._times_s:
            raise CameraError(f"no frames were written to {self.path}", "check that the camera delivers frames")
        self._finished = True
        files = {p.name: p for p in sorted(self._temp.iterdir())}
        sidecars: list[Path] = []
        try:
            for file in files.values():
                fsync_path(file)
            fsync_path(self._temp)
            sha256 = sha256_listing(files)
            times = np.asarray(self._times_s)
            relative = times - times[0]
            ensure_not_taken(self.path)
            sidecars = self._place_sidecars(relative)
            os.replace(self._temp, self.path)
            sidecars = []
            fsync_path(self.path.parent)
        except BaseException as err:
            shutil.rmtree(self._temp, ignore_errors=True)
            for written in sidecars:
                written.unlink(missing_ok=True)
            if isinstance(err, OSError):
                raise CameraError(f"cannot finish frames {self.path} ({err.strerror})",
                                  "check free disk space and permissions") from err
            raise
        return Recording(path=self.path, timestamps_path=timestamps_path_for(self.path), frames=len(times),
                         fps=self.settings.fps, width=self.settings.width, height=self.settings.height,
                         format="images", clock=self.clock, started_at_s=float(times[0]),
                         timestamps_s=relative.tolist(), sha256=sha256)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None or not self._finished:
            self._finished = True
            shutil.rmtree(self._temp, ignore_errors=True)
