"""The common shape of every video reader: a context manager iterating `(frame number, t_s, gray_frame)`.

Timestamps come, in order of preference, from a `<video>.timestamps.csv` sidecar written by labrig's cameras,
from an image sequence's frame numbers, from the file's own time stamps, or from index / fps. A frame rate the
caller passes is checked against the recording's own (sidecar, Photron header) rather than silently replacing
it; frames missing from the recording (numbering or time-stamp gaps) are skipped in the numbering and listed.
"""

from __future__ import annotations

import bisect
import csv
import math
from abc import ABC, abstractmethod
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

import numpy as np

from labrig.analysis.video.errors import VideoError

Frame = tuple[int, float, np.ndarray]


def sidecar_path(video_path: Path) -> Path:
    """Where labrig's cameras write per-frame timestamps for `video_path`."""
    return Path(f"{video_path}.timestamps.csv")


def read_timestamps_sidecar(path: Path) -> dict[int, float]:
    """Read a `frame,t_s` CSV into {frame: t_s}; raises VideoError if it is malformed or not increasing."""
    try:
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            if reader.fieldnames is None or not {"frame", "t_s"} <= set(reader.fieldnames):
                raise VideoError(f"{path.name} lacks the columns frame,t_s — fix the header or delete the sidecar")
            times = {int(row["frame"]): float(row["t_s"]) for row in reader}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise VideoError(f"cannot read timestamps sidecar {path.name} ({exc}) — fix it or delete it") from None
    if not times:
        raise VideoError(f"timestamps sidecar {path.name} has no rows — fix it or delete it")
    ordered = [times[k] for k in sorted(times)]
    if not all(math.isfinite(t) for t in ordered) or any(b <= a for a, b in zip(ordered, ordered[1:])):
        raise VideoError(f"timestamps in {path.name} are not finite and increasing — fix it or delete it")
    return times


RATE_TOLERANCE = 0.01  # a given --fps this far (relative) from the recording's own rate disagrees with it
MISSING_LISTED = 1000  # at most this many missing frame numbers are listed (all are counted)


class VideoSource(ABC):
    """A video opened for sequential reading; iterate it for `(frame, t_s, image)` with images 2-D uint8/uint16.

    `frame` is the recording's frame number counted from its first frame: the index, unless frames are missing
    (a gap in an image sequence's file numbers, or in the sidecar's or the container's time stamps), which are
    then skipped and listed in `missing_frames`. Attributes: `fps`, `frame_count` (None if the file does not
    say), `size` (width, height), `bit_depth`, `timestamps_from` (where t_s comes from), `frames_read`, and
    `warnings` about the file. A given `fps` is checked against the recording's own times: against a sidecar or
    a Photron header a disagreement is a `VideoError` naming both; against a container's rate (often a
    playback rate for high-speed exports) the given rate wins and a warning says so.
    """

    def __init__(self, path: Path, fps: float | None, native_fps: float | None, what: str) -> None:
        self.path = path
        self.warnings: list[str] = []
        self.frames_read = 0
        self.missing_frames: list[int] = []
        self.missing_count = 0
        self.lossy = False  # compressed with loss (MJPEG, H.264...): the tracker's bias floor is higher
        self._sidecar: dict[int, float] | None = None
        self._sidecar_keys: list[int] = []
        self._sidecar_gap_noted = False
        self._numbers: list[int] | None = None  # frame numbers from the file names (image sequences)
        self._last: tuple[int, float] | None = None  # (frame number, time) of the previous frame
        self._file_times = False  # the container's own time stamps are in use
        self._native_fps = native_fps if native_fps is not None and math.isfinite(native_fps) and native_fps > 0 \
            else None
        self._given = fps is not None
        if fps is not None and not (math.isfinite(fps) and fps > 0):
            raise VideoError(f"frame rate {fps} is not a positive number — pass e.g. --fps 60")
        sidecar = sidecar_path(path)
        if sidecar.is_file():
            self._sidecar = read_timestamps_sidecar(sidecar)
            self._sidecar_keys = sorted(self._sidecar)
            times = np.array([self._sidecar[k] for k in self._sidecar_keys])
            sidecar_fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else (fps or self._native_fps)
            if sidecar_fps is None:
                raise VideoError(f"{sidecar.name} has one row and {path.name} no frame rate — pass --fps")
            self.timestamps_from = "timestamps sidecar"
            if fps is not None:
                _check_agrees(fps, sidecar_fps, f"the timestamps sidecar {sidecar.name}",
                              "drop --fps to use the recorded times, or fix or delete the sidecar")
                self.timestamps_from += f" (agrees with the given {fps:g} fps)"
            self.fps = float(sidecar_fps)
        elif fps is not None:
            self.fps = float(fps)
            self.timestamps_from = "frame number / fps (given)"
            if self._native_fps is not None and what != "container":
                _check_agrees(fps, self._native_fps, f"the {what} of {path.name}",
                              "drop --fps to use the recording's rate, or correct the header")
                self.timestamps_from = f"frame number / fps (given; agrees with the {what})"
            elif self._native_fps is not None and abs(fps / self._native_fps - 1) > RATE_TOLERANCE:
                self.warnings.append(f"the given {fps:g} fps replaces the {self._native_fps:g} fps {path.name} "
                                     "says (a playback rate?); times are frame numbers / the given fps")
        elif self._native_fps is not None:
            self.fps = float(self._native_fps)
            self.timestamps_from = f"frame number / fps ({what})"
        else:
            raise VideoError(f"{path.name} does not say its frame rate — pass it, e.g. --fps 60")

    frame_count: int | None
    size: tuple[int, int]
    bit_depth: int

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        self._last = None
        self.missing_frames, self.missing_count = [], 0
        for index, frame, file_time in self._frames():
            self.frames_read = index + 1
            number, t_s = self._timed(index, file_time)
            if self._last is not None and number > self._last[0] + 1:
                gap = range(self._last[0] + 1, number)
                self.missing_count += len(gap)
                self.missing_frames += list(gap)[:max(0, MISSING_LISTED - len(self.missing_frames))]
            self._last = (number, t_s)
            yield number, t_s, frame
        if self.frames_read == 0:
            raise VideoError(f"{self.path.name} contains no frames that can be decoded — check the recording")

    def close(self) -> None:  # noqa: B027 (an optional hook: a no-op unless the subclass needs it)
        """Release the file; safe to call twice."""

    @abstractmethod
    def _frames(self) -> Iterator[tuple[int, np.ndarray, float | None]]:
        """Yield (index, 2-D frame, the file's own time stamp or None); raise VideoError on a bad frame."""

    def _timed(self, index: int, file_time: float | None) -> tuple[int, float]:
        """(frame number, time) of the frame at `index`: from the sidecar, the file names, the container's own
        time stamps, or the index and the frame rate, in that order."""
        if self._sidecar is not None:
            t_s = self._sidecar_time(index)
            if self._numbers is not None:
                return self._numbers[index], t_s
            return self._number_after(t_s, index), t_s
        if self._numbers is not None:
            return self._numbers[index], self._numbers[index] / self.fps
        if file_time is not None:
            rate = self._native_fps or self.fps
            if not self._file_times and abs(file_time - index / rate) > max(1.5e-3, 0.1 / rate):
                self._file_times = True
                self.timestamps_from = "file time stamps" + (" x container fps / given fps" if self._given else "")
            if self._file_times:
                t_s = file_time * rate / self.fps if self._given else file_time
                return self._number_after(t_s, index), t_s
        return index, index / self.fps

    def _number_after(self, t_s: float, index: int) -> int:
        """The frame number of a frame at `t_s`: one more than the last, plus any whole periods skipped."""
        if self._last is None:
            return 0 if index == 0 else index
        number, last_t = self._last
        return number + max(1, int(round((t_s - last_t) * self.fps)))

    def _sidecar_time(self, index: int) -> float:
        assert self._sidecar is not None
        if index in self._sidecar:
            return self._sidecar[index]
        if not self._sidecar_gap_noted:
            self._sidecar_gap_noted = True
            self.warnings.append(f"timestamps sidecar has no row for frame {index} (and maybe others);"
                                 " those frames are timed from the previous row and the frame rate")
        position = bisect.bisect_left(self._sidecar_keys, index)
        if position == 0:
            return index / self.fps
        last = self._sidecar_keys[position - 1]
        return self._sidecar[last] + (index - last) / self.fps


def _check_agrees(given: float, own: float, what: str, fix: str) -> None:
    """Raise a one-line VideoError if the given frame rate is not the recording's own."""
    if abs(given / own - 1.0) > RATE_TOLERANCE:
        raise VideoError(f"--fps {given:g} disagrees with {what} ({own:.6g} fps) — {fix}")
