"""The common shape of every video reader: a context manager iterating `(index, t_s, gray_frame)`.

Timestamps come, in order of preference, from an explicit frame rate the caller passes, from a
`<video>.timestamps.csv` sidecar written by labrig's cameras, from the file itself, or from index / fps.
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


class VideoSource(ABC):
    """A video opened for sequential reading; iterate it for `(index, t_s, frame)` with frames 2-D uint8/uint16.

    Attributes: `fps`, `frame_count` (None if the file does not say), `size` (width, height), `bit_depth`,
    `timestamps_from` (where t_s comes from), `frames_read`, and `warnings` about the file.
    """

    def __init__(self, path: Path, fps: float | None, native_fps: float | None, what: str) -> None:
        self.path = path
        self.warnings: list[str] = []
        self.frames_read = 0
        self.lossy = False  # compressed with loss (MJPEG, H.264...): the tracker's bias floor is higher
        self._sidecar: dict[int, float] | None = None
        self._sidecar_keys: list[int] = []
        self._sidecar_gap_noted = False
        if fps is not None:
            if not (math.isfinite(fps) and fps > 0):
                raise VideoError(f"frame rate {fps} is not a positive number — pass e.g. --fps 60")
            self.fps = float(fps)
            self.timestamps_from = "index / fps (given)"
        else:
            sidecar = sidecar_path(path)
            if sidecar.is_file():
                self._sidecar = read_timestamps_sidecar(sidecar)
                self._sidecar_keys = sorted(self._sidecar)
                times = np.array([self._sidecar[k] for k in sorted(self._sidecar)])
                sidecar_fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else native_fps
                if sidecar_fps is None:
                    raise VideoError(f"{sidecar.name} has one row and {path.name} no frame rate — pass --fps")
                self.fps = float(sidecar_fps)
                self.timestamps_from = "timestamps sidecar"
            elif native_fps is not None and math.isfinite(native_fps) and native_fps > 0:
                self.fps = float(native_fps)
                self.timestamps_from = f"index / fps ({what})"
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
        for index, frame, file_time in self._frames():
            self.frames_read = index + 1
            yield index, self._time(index, file_time), frame
        if self.frames_read == 0:
            raise VideoError(f"{self.path.name} contains no frames that can be decoded — check the recording")

    def close(self) -> None:  # noqa: B027 (an optional hook: a no-op unless the subclass needs it)
        """Release the file; safe to call twice."""

    @abstractmethod
    def _frames(self) -> Iterator[tuple[int, np.ndarray, float | None]]:
        """Yield (index, 2-D frame, the file's own time stamp or None); raise VideoError on a bad frame."""

    def _time(self, index: int, file_time: float | None) -> float:
        if self.timestamps_from.startswith("index / fps (given)"):
            return index / self.fps
        if self._sidecar is not None:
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
        if file_time is not None:
            nominal = index / self.fps
            if abs(file_time - nominal) > max(1.5e-3, 0.1 / self.fps):
                self.timestamps_from = "file time stamps"
                return file_time
            if self.timestamps_from == "file time stamps":
                return file_time
        return index / self.fps
