"""A UVC/USB camera, a stream URL or a video file read through OpenCV's VideoCapture.

Settings are requests to the device, so they are read back after setting: a frame size that differs,
or a frame rate more than `fps_tolerance` (relative) off, raises CameraError; a smaller fps difference
(59.94 for 60) only warns and recordings use the actual rate. A device that reports no frame rate
(0, as many streams do) warns and the requested rate is used as the nominal one; the measured frame
times in the sidecar are the truth either way. Frames are grabbed on a background thread (so encoding
never stalls the device) and stamped with `time.monotonic()` right after each grab. A video file
source is read as fast as it decodes (useful for tests), so its timestamps are read times.
"""

from __future__ import annotations

import math
import queue
import threading
import time
import warnings
from collections.abc import Callable, Generator
from contextlib import closing
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from labrig.drivers.camera.base import Camera, CameraError, CameraSettings, CameraWarning, Recording, frame_count
from labrig.drivers.camera.writer import VideoFileWriter


class Capture(Protocol):
    """The part of cv2.VideoCapture this driver uses."""

    def isOpened(self) -> bool: ...  # noqa: N802 (OpenCV's names)
    def set(self, prop_id: int, value: float) -> bool: ...
    def get(self, prop_id: int) -> float: ...
    def grab(self) -> bool: ...
    def retrieve(self) -> tuple[bool, np.ndarray]: ...
    def release(self) -> None: ...
    def getBackendName(self) -> str: ...  # noqa: N802


CaptureFactory = Callable[[int | str, int], Capture]

_MAX_REPORTED_FPS = 10_000.0  # some streams report 90000 (the RTP clock), which is not a frame rate
_BUFFER_DRAIN_GRABS = 8


class OpenCVCamera(Camera):
    """A VideoCapture device, stream or file behind the Camera interface.

    `source` is a device index (an all-digit string counts as one), a device path, a stream URL or a
    video file. `capture_fourcc` is the pixel format asked of live devices before the size (many UVC
    cameras reach 1280×720 at 60 fps only in MJPG); `None` leaves the device's default. A live device
    that delivers less than `min_rate_fraction` of its frame rate fails the recording; one that gives
    no frame for `frame_timeout_s` while recording (or `open_timeout_s` when opened) fails too.
    `capture_factory` builds the capture (cv2.VideoCapture; tests pass a stand-in device).
    """

    def __init__(
        self,
        source: int | str,
        settings: CameraSettings,
        *,
        fps_tolerance: float = 0.02,
        capture_fourcc: str | None = "MJPG",
        frame_timeout_s: float = 2.0,
        open_timeout_s: float = 5.0,
        min_rate_fraction: float = 0.8,
        api_preference: int = cv2.CAP_ANY,
        capture_factory: CaptureFactory = cv2.VideoCapture,  # type: ignore[assignment]  # cv2.VideoCapture is overloaded; its (source, api) form is the one used
    ) -> None:
        super().__init__()
        if capture_fourcc is not None and len(capture_fourcc) != 4:
            raise CameraError(f"capture fourcc {capture_fourcc!r} is not four characters", "use e.g. 'MJPG' or 'YUYV'")
        numbered = isinstance(source, str) and source.isascii() and source.isdigit()
        self.source: int | str = int(source) if numbered else source
        self._requested = settings
        self._actual: CameraSettings | None = None
        self._fps_tolerance = fps_tolerance
        self._capture_fourcc = capture_fourcc
        self._frame_timeout_s = frame_timeout_s
        self._open_timeout_s = open_timeout_s
        self._min_rate_fraction = min_rate_fraction
        self._api_preference = api_preference
        self._capture_factory = capture_factory
        self._capture: Capture | None = None
        self._grabber: threading.Thread | None = None
        self._identity = ""

    @property
    def is_file(self) -> bool:
        """True if the source is an existing video file rather than a live device or stream."""
        return isinstance(self.source, str) and Path(self.source).is_file()

    @property
    def settings(self) -> CameraSettings:
        """The read-back settings once open; before that, the requested ones."""
        return self._actual or self._requested

    def describe(self) -> str:
        return self._identity or f"opencv camera {self.source!r} (not open)"

    def _open(self) -> None:
        if self._grabber is not None and self._grabber.is_alive():
            raise CameraError(
                f"camera {self.source!r} is still stuck in an earlier grab", "unplug and replug it, or restart"
            )
        self._grabber = None
        capture = self._capture_factory(self.source, self._api_preference)
        if not capture.isOpened():
            capture.release()
            raise CameraError(
                f"cannot open camera {self.source!r}",
                "check it is plugged in and not used by another program, "
                "and that the device index, path or URL is right",
            )
        try:
            if not self.is_file:
                self._request(capture)
            self._actual = self._read_back(capture)
            if not self.is_file:
                self._check_first_frame(capture)
        except BaseException:
            if self._grabber is None:
                capture.release()
            raise
        self._capture = capture
        fourcc = _fourcc_text(capture.get(cv2.CAP_PROP_FOURCC))
        a = self._actual
        self._identity = (
            f"opencv camera {self.source!r} via {capture.getBackendName()}, {a.width}x{a.height} @ {a.fps:g} fps, "
            f"capture {fourcc or 'unknown'} → {a.codec}"
        )

    def _close(self) -> None:
        if self._grabber is not None:
            self._grabber.join(timeout=self._frame_timeout_s)
            self._grabber = None
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _request(self, capture: Capture) -> None:
        if self._capture_fourcc:
            capture.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*self._capture_fourcc))
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, self._requested.width)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self._requested.height)
        capture.set(cv2.CAP_PROP_FPS, self._requested.fps)

    def _read_back(self, capture: Capture) -> CameraSettings:
        want = self._requested
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        if (width, height) != (want.width, want.height):
            raise CameraError(
                f"camera {self.source!r} gives {width}x{height} frames, not the requested {want.width}x{want.height}",
                "set camera width/height to a size it supports (Linux: v4l2-ctl --list-formats-ext)",
            )
        if not (math.isfinite(fps) and 0 < fps <= _MAX_REPORTED_FPS):
            warnings.warn(
                f"camera {self.source!r} does not report its frame rate; assuming the requested {want.fps:g} fps "
                "(the timestamps sidecar holds the measured frame times)",
                CameraWarning,
                stacklevel=4,
            )
            fps = want.fps
        mismatch = abs(fps - want.fps) / want.fps
        if mismatch > self._fps_tolerance:
            raise CameraError(
                f"camera {self.source!r} runs at {fps:g} fps, not the requested {want.fps:g}",
                "set camera fps to a rate it supports",
            )
        if mismatch > 0:
            warnings.warn(
                f"camera {self.source!r} runs at {fps:g} fps instead of {want.fps:g}; recordings use {fps:g}",
                CameraWarning,
                stacklevel=4,
            )
        return CameraSettings(fps=fps, width=width, height=height, codec=want.codec)

    def _check_first_frame(self, capture: Capture) -> None:
        """Grab one frame (on a thread, bounded by `open_timeout_s`) and check its size against the read-back."""
        grabbed: list[np.ndarray | None] = []
        probe = threading.Thread(
            target=lambda: grabbed.append(capture.retrieve()[1] if capture.grab() else None),
            name="opencv-probe",
            daemon=True,
        )
        probe.start()
        probe.join(self._open_timeout_s)
        if probe.is_alive():
            self._grabber = probe  # still blocked inside the device: releasing it now could crash OpenCV
            raise CameraError(
                f"camera {self.source!r} opened but delivered no frame within {self._open_timeout_s:g} s",
                "check the cable or stream and that no other program holds the camera",
            )
        frame = grabbed[0] if grabbed else None
        if frame is None:
            raise CameraError(
                f"camera {self.source!r} opened but delivers no frames",
                "check the cable, the stream, and that no other program holds the camera",
            )
        assert self._actual is not None
        if frame.shape[:2] != (self._actual.height, self._actual.width):
            raise CameraError(
                f"camera {self.source!r} reports {self._actual.width}x{self._actual.height} but delivers "
                f"{frame.shape[1]}x{frame.shape[0]} frames",
                f"set camera width/height to {frame.shape[1]}x{frame.shape[0]}",
            )

    def _record(self, duration_s: float, dest_stem: Path) -> Recording:
        assert self._capture is not None and self._actual is not None
        if self._grabber is not None and self._grabber.is_alive():
            raise CameraError(f"camera {self.source!r} is still stuck in a previous grab", "close and reopen it")
        n_frames = frame_count(duration_s, self._actual.fps)
        with VideoFileWriter(dest_stem, self._actual, clock="monotonic", on_frame=self._emit_frame) as writer:
            times: list[float] = []
            with closing(self._frames(n_frames)) as frames:  # stops the grabber even if writing fails
                for frame, t_s in frames:
                    writer.write(frame, t_s)
                    times.append(t_s)
            if not self.is_file:
                self._check_delivered_rate(times)
            return writer.commit()

    def _frames(self, n_frames: int) -> Generator[tuple[np.ndarray, float], None, None]:
        """Yield `n_frames` (frame, monotonic time) pairs from a grabber thread, or raise CameraError."""
        assert self._capture is not None and self._actual is not None
        items: queue.Queue[tuple[str, Any, float]] = queue.Queue(maxsize=int(min(max(self._actual.fps / 2, 8), 64)))
        stop = threading.Event()
        # Live devices queue frames while nobody reads; those are dropped so timestamps are of fresh frames.
        drain_s = None if self.is_file else 0.5 / self._actual.fps
        self._grabber = threading.Thread(
            target=_grab_frames,
            args=(self._capture, n_frames, items, stop, drain_s),
            name="opencv-grabber",
            daemon=True,
        )
        self._grabber.start()
        delivered = 0
        try:
            while delivered < n_frames:
                try:
                    kind, payload, t_s = items.get(timeout=self._frame_timeout_s)
                except queue.Empty:
                    raise CameraError(
                        f"camera {self.source!r} stopped delivering frames (none for {self._frame_timeout_s:g} s "
                        f"after {delivered} of {n_frames})",
                        "check the cable or stream, then reopen the camera",
                    ) from None
                if kind == "error":
                    reason = " ".join(str(payload).split())  # cv2.error messages span several lines
                    raise CameraError(
                        f"camera {self.source!r} failed while grabbing ({reason})", "reopen the camera"
                    ) from payload
                if kind == "end":
                    raise self._stopped(delivered, n_frames)
                yield payload, t_s
                delivered += 1
        finally:
            stop.set()
            _drain(items)
            self._grabber.join(timeout=self._frame_timeout_s)
            if not self._grabber.is_alive():
                self._grabber = None

    def _stopped(self, delivered: int, wanted: int) -> CameraError:
        hint = "the video file is shorter than the recording" if self.is_file else "check the cable or stream"
        return CameraError(
            f"camera {self.source!r} stopped delivering frames after {delivered} of {wanted}", f"{hint}, then retry"
        )

    def _check_delivered_rate(self, times: list[float]) -> None:
        assert self._actual is not None
        if len(times) < 3 or times[-1] <= times[0]:
            return
        measured = (len(times) - 1) / (times[-1] - times[0])
        if measured < self._min_rate_fraction * self._actual.fps:
            raise CameraError(
                f"camera {self.source!r} delivered {measured:.1f} fps although it reports {self._actual.fps:g}",
                "lower the resolution, capture in MJPG, or add light (auto-exposure lengthens frames)",
            )


def _grab_frames(
    capture: Capture,
    n_frames: int,
    items: queue.Queue[tuple[str, Any, float]],
    stop: threading.Event,
    drain_s: float | None,
) -> None:
    """Grabber thread body: drop buffered frames, then grab, stamp, retrieve and queue `n_frames`.

    With `drain_s` set, frames are grabbed and dropped until one grab waited at least `drain_s`
    (the driver's buffer is empty) or `_BUFFER_DRAIN_GRABS` were dropped.
    """
    try:
        if drain_s is not None:
            for _ in range(_BUFFER_DRAIN_GRABS):
                started = time.monotonic()
                if stop.is_set() or not capture.grab():
                    break
                if time.monotonic() - started >= drain_s:
                    break
        for _ in range(n_frames):
            if stop.is_set():
                return
            ok = capture.grab()
            t_s = time.monotonic()
            frame = capture.retrieve()[1] if ok else None
            item = ("frame", frame, t_s) if frame is not None else ("end", None, t_s)
            while not stop.is_set():
                try:
                    items.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if item[0] == "end":
                return
    except Exception as err:  # noqa: BLE001 - handed to the recording thread, which raises CameraError
        items.put(("error", err, time.monotonic()))


def _drain(items: queue.Queue[Any]) -> None:
    while True:
        try:
            items.get_nowait()
        except queue.Empty:
            return


def _fourcc_text(code: float) -> str:
    value = int(code)
    text = "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))
    return text if text.isprintable() and text.strip() else ""
