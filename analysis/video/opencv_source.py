"""Read AVI/MP4/MKV (MJPG, raw, FFV1, ...) through OpenCV's FFmpeg backend, strictly sequentially.

Frames are counted here rather than trusted from seeking, and decoded straight to the luma plane when the
stream allows it (the same grey values as BGR-to-grey, without the colour conversion).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from labrig.analysis.video.errors import VideoError
from labrig.analysis.video.source import VideoSource

_LUMA_TOLERANCE = 1.5  # mean |luma - BGR2GRAY| allowed for the fast path (full-range streams agree to ~0)


# Codecs that store the camera's pixels exactly: raw (0 / DIB / Y800 / GREY), FFV1, HuffYUV, PNG, lossless JPEG-LS.
_LOSSLESS_FOURCC = {b"\0\0\0\0", b"DIB ", b"Y800", b"GREY", b"Y8  ", b"FFV1", b"HFYU", b"FFVH", b"MPNG", b"PNG ",
                    b"LJPG", b"RAW ", b"RGBA", b"I420", b"YV12"}


class OpenCVSource(VideoSource):
    """A container file opened with cv2.VideoCapture (FFmpeg backend)."""

    def __init__(self, path: Path, fps: float | None = None) -> None:
        with _quiet_opencv():  # FFmpeg's own warning for a non-video says nothing the error below does not
            capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        if not capture.isOpened():
            capture.release()
            raise VideoError(f"{path.name} is not a video OpenCV can open — give an AVI/MP4/MKV (MJPG, raw or "
                             "FFV1), a folder of TIFF/PNG frames, or a Photron .cih/.cihx")
        try:
            native = capture.get(cv2.CAP_PROP_FPS)
            super().__init__(path, fps, native if native and native > 0 else None, "container")
        except VideoError:
            capture.release()
            raise
        count = int(round(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
        self.frame_count = count if count > 0 else None
        self.size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.bit_depth = 8
        fourcc = (int(capture.get(cv2.CAP_PROP_FOURCC)) & 0xFFFFFFFF).to_bytes(4, "little")
        self.lossy = fourcc.upper() not in _LOSSLESS_FOURCC
        self._capture: cv2.VideoCapture | None = capture
        self._exact_count = path.suffix.lower() == ".avi"

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def _frames(self) -> Iterator[tuple[int, np.ndarray, float | None]]:
        if self._capture is None:
            raise VideoError(f"{self.path.name} is closed — open it again with open_video()")
        if self.frames_read:  # iterated before: start again from the first frame
            self._capture.release()
            self._capture = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        ok, bgr = self._capture.read()
        if not ok:
            return
        first = _to_gray(bgr)
        luma_capture = self._luma_capture(first)
        yield 0, first, self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1e3
        if luma_capture is not None:
            self._capture.release()
            self._capture = luma_capture
        pixel_format = (int(self._capture.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)) & 0xFFFFFFFF).to_bytes(4, "little")
        quiet = luma_capture is not None and pixel_format != b"Y800"  # only non-grey streams warn
        index = 1
        while True:
            if quiet:
                with _quiet_opencv():  # FFmpeg warns that it returns the luma plane "as 8UC1"; that is intended
                    ok, frame = self._capture.read()
            else:
                ok, frame = self._capture.read()
            if not ok:
                break
            if luma_capture is None:
                frame = _to_gray(frame)
            yield index, frame, self._capture.get(cv2.CAP_PROP_POS_MSEC) / 1e3
            index += 1
        self._check_complete(index)

    def _luma_capture(self, first_gray: np.ndarray) -> cv2.VideoCapture | None:
        """A second capture returning the raw luma plane, positioned after frame 0, if it matches the grey."""
        with _quiet_opencv():
            capture = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
            capture.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            ok, luma = capture.read()
        matches = (ok and luma.ndim == 2 and luma.dtype == np.uint8 and luma.shape == first_gray.shape
                   and float(cv2.absdiff(luma, first_gray).mean()) <= _LUMA_TOLERANCE)
        if matches:
            return capture
        capture.release()
        return None

    def _check_complete(self, decoded: int) -> None:
        expected = self.frame_count
        if expected is None:
            return
        slack = 0 if self._exact_count else 2  # MP4/MKV counts are estimated from the duration
        if decoded < expected - slack:
            raise VideoError(f"{self.path.name} stopped decoding after {decoded} good frames of {expected} "
                             "announced — the file is truncated or corrupt; the good frames were kept",
                             good_frames=decoded)


@contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Silence OpenCV warnings for a moment, restoring the caller's log level."""
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(previous)


def _to_gray(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return frame
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
