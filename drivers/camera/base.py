"""The one camera interface every backend (sim, opencv, folder) implements, and what a recording is."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path
from types import TracebackType
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field

from labrig.drivers.errors import DriverError

Codec = Literal["MJPG", "FFV1", "raw"]
RecordingFormat = Literal["MJPG", "FFV1", "raw", "mraw", "video", "images"]
ClockKind = Literal["virtual", "monotonic", "nominal"]


class CameraError(DriverError):
    """A camera that cannot open, cannot do what was asked, or fails while recording."""


class CameraWarning(UserWarning):
    """A camera or recording close to, but not exactly, what was asked; the recording is still usable."""


class CameraSettings(BaseModel):
    """Frame rate, frame size and the codec recordings are written with.

    MJPG is the default: per research/tracking.md it costs at most 0.005 px of tracking accuracy and
    decodes about 7x faster than FFV1; choose FFV1 (lossless MKV) or raw (uncompressed AVI) for
    archival-grade data.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    fps: float = Field(60.0, gt=0, le=1e6, description="frames per second")
    width: int = Field(1280, gt=0, le=16384, description="frame width in px")
    height: int = Field(720, gt=0, le=16384, description="frame height in px")
    codec: Codec = "MJPG"


class Recording(BaseModel):
    """One finished recording on disk, as the step journal stores it.

    `path` is the video file, the .cih/.cihx header beside its .mraw, or an image-sequence folder.
    `timestamps_s` are relative to the first frame (so the first is 0); `started_at_s` is the first
    frame's time on the camera's own clock (`clock` says which). `sha256` is the file's SHA-256; for a
    header + .mraw pair or an image folder it is `writer.sha256_listing` of the files, named relative
    to the folder holding the pair, or to the image folder.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    path: Path
    timestamps_path: Path
    frames: int = Field(ge=1)
    fps: float = Field(gt=0)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    format: RecordingFormat
    clock: ClockKind
    started_at_s: float
    timestamps_s: list[float]
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")

    @property
    def duration_s(self) -> float:
        """Span covered by the frames: last timestamp plus one nominal frame period."""
        return self.timestamps_s[-1] + 1.0 / self.fps


def frame_count(duration_s: float, fps: float) -> int:
    """Number of frames a recording of `duration_s` holds at `fps` (at least one)."""
    return max(1, round(duration_s * fps))


class Camera(ABC):
    """A camera the bench opens once, records from once per step, and closes.

    Subclasses implement `_open`, `_close`, `_record`, `settings` and `describe`; this base checks
    the arguments and the open state so every backend fails the same way.
    """

    def __init__(self) -> None:
        self._is_open = False

    @property
    def is_open(self) -> bool:
        """True between a successful `open()` and `close()`."""
        return self._is_open

    def open(self) -> None:
        """Connect to the camera and apply the settings; opening an open camera does nothing."""
        if not self._is_open:
            self._open()
            self._is_open = True

    def close(self) -> None:
        """Release the camera; safe to call more than once."""
        if self._is_open:
            try:
                self._close()
            finally:
                self._is_open = False

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    @abstractmethod
    def settings(self) -> CameraSettings:
        """The settings the camera actually runs with (read back, not merely requested)."""

    @abstractmethod
    def describe(self) -> str:
        """One line identifying the camera for the session manifest."""

    def record(self, duration_s: float, dest_stem: Path) -> Recording:
        """Record `duration_s` seconds to `dest_stem` + the format's suffix, with its timestamps sidecar.

        The files appear under their final names only once complete and fsynced; on failure a
        `CameraError` is raised and no file is left under a final name.
        """
        if not self._is_open:
            raise CameraError(f"{self.describe()} is not open", "call open() first or use it in a with-block")
        if not (isinstance(duration_s, int | float) and math.isfinite(duration_s) and duration_s > 0):
            raise CameraError(f"recording duration {duration_s!r} s is invalid", "give a positive number of seconds")
        dest_stem = Path(dest_stem)
        if not dest_stem.name:
            raise CameraError(
                f"recording destination {str(dest_stem)!r} has no file name", "give a path like videos/step_001"
            )
        try:
            dest_stem.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise CameraError(
                f"cannot create folder {dest_stem.parent} for recordings ({err.strerror})",
                "check the path and permissions",
            ) from err
        return self._record(float(duration_s), dest_stem)

    @abstractmethod
    def _open(self) -> None:
        """Backend-specific connection; raise CameraError if the camera cannot be used."""

    @abstractmethod
    def _close(self) -> None:
        """Backend-specific release."""

    @abstractmethod
    def _record(self, duration_s: float, dest_stem: Path) -> Recording:
        """Backend-specific recording; arguments are already validated."""
