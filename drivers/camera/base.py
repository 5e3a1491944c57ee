"""The one camera interface every backend (sim, opencv, folder, basler) implements, and what a recording is.

A recording is armed (destination and length fixed, the camera made ready, e.g. waiting for a hardware
trigger), triggered (started now, or told when the generator's trigger arrived) and finished (frames
collected and committed). `record()` does all three for a recording started on the host's clock.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import ClassVar, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from labrig.drivers.errors import DriverError

Codec = Literal["MJPG", "FFV1", "raw"]
RecordingFormat = Literal["MJPG", "FFV1", "raw", "mraw", "video", "images"]
ClockKind = Literal["virtual", "monotonic", "nominal", "camera"]
StartMode = Literal["time", "sync"]
#: Called with (frame index, frame, camera-clock time in s) for every frame a recording keeps.
FrameCallback = Callable[[int, np.ndarray, float], None]
#: Bytes per pixel each codec takes on disk, as measured on rendered scenes (the dry-run estimate uses it).
BYTES_PER_PIXEL: dict[str, float] = {"MJPG": 0.12, "FFV1": 0.6, "raw": 1.0}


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
    frame's time on the camera's own clock (`clock` says which; "camera": the camera's timestamp ticks,
    "nominal": frame counter / fps). `sha256` is the file's SHA-256; for a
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
    dropped_frames: int = Field(0, ge=0, description="frames the camera's counter says were lost")

    @property
    def duration_s(self) -> float:
        """Span covered by the frames: last timestamp plus one nominal frame period."""
        return self.timestamps_s[-1] + 1.0 / self.fps


@dataclass(frozen=True)
class ArmedRecording:
    """A recording made ready but not finished: where it goes, how long, and how it is started.

    `delay_s` is how long after the trigger the first frame is taken (sync: the settle time).
    `triggered_at_s` is set by `Camera.trigger` to the trigger's time on the camera clock, if known.
    """

    duration_s: float
    dest_stem: Path
    start: StartMode
    delay_s: float = 0.0
    triggered_at_s: float | None = None


def frame_count(duration_s: float, fps: float) -> int:
    """Number of frames a recording of `duration_s` holds at `fps` (at least one)."""
    return max(1, round(duration_s * fps))


class Camera(ABC):
    """A camera the bench opens once, records from once per step, and closes.

    Subclasses implement `_open`, `_close`, `_record`, `settings` and `describe`; this base checks
    the arguments and the open state so every backend fails the same way. A backend that can start on
    the generator's trigger sets `supports_sync` and overrides `_arm`/`_trigger`/`_finish`; the others
    record the whole armed recording in `_finish`. Frame callbacks see every frame a recording keeps.
    """

    supports_sync: ClassVar[bool] = False
    _on_captured: Callable[[], None] | None = None

    def __init__(self) -> None:
        self._is_open = False
        self._armed: ArmedRecording | None = None
        self._frame_callbacks: list[FrameCallback] = []

    @classmethod
    def bytes_per_frame(cls, settings: CameraSettings) -> float:
        """Disk bytes one recorded frame takes (the dry-run estimate); backends with other formats override it."""
        return BYTES_PER_PIXEL[settings.codec] * settings.width * settings.height

    def add_frame_callback(self, callback: FrameCallback) -> None:
        """Call `callback(index, frame, t_s)` for every frame recorded from now on (e.g. a live view)."""
        self._frame_callbacks.append(callback)

    def remove_frame_callback(self, callback: FrameCallback) -> None:
        self._frame_callbacks.remove(callback)

    def _emit_frame(self, index: int, frame: np.ndarray, t_s: float) -> None:
        """Show the frame to every subscriber; one that raises is dropped with a warning, the recording goes on."""
        for callback in list(self._frame_callbacks):
            try:
                callback(index, frame, t_s)
            except Exception as err:  # noqa: BLE001 - a viewer's bug must not cost the recording
                self._frame_callbacks.remove(callback)
                warnings.warn(f"frame callback {getattr(callback, '__name__', callback)!r} failed ({err}); "
                              "it gets no more frames", CameraWarning, stacklevel=2)

    def details(self) -> dict[str, str]:
        """Model, serial and the settings the camera runs with, for `labrig bench check`."""
        s = self.settings
        return {"model": type(self).__name__, "serial": "n/a",
                "settings": f"{s.width}x{s.height} @ {s.fps:g} fps, {s.codec}"}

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
                self.disarm()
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
        self.arm(duration_s, dest_stem)
        self.trigger()
        return self.finish()

    def arm(self, duration_s: float, dest_stem: Path, *, start: StartMode = "time", delay_s: float = 0.0) -> None:
        """Make a recording ready: `start="sync"` waits for the generator's trigger, then `delay_s`.

        An earlier armed recording that was never finished is dropped first.
        """
        if start == "sync" and not self.supports_sync:
            raise CameraError(f"{self.describe()} cannot start on the generator's trigger",
                              "set camera.start_on = 'time' for this backend")
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise CameraError(f"trigger delay {delay_s!r} s is invalid", "give a non-negative number of seconds")
        dest_stem = self._checked(duration_s, dest_stem)
        self.disarm()
        armed = ArmedRecording(float(duration_s), dest_stem, start, float(delay_s))
        self._arm(armed)
        self._armed = armed

    def trigger(self, at_s: float | None = None) -> None:
        """Start the armed recording: now (`time`), or note that the trigger arrived at camera time `at_s`."""
        armed = self._require_armed()
        self._armed = ArmedRecording(armed.duration_s, armed.dest_stem, armed.start, armed.delay_s, at_s)
        self._trigger(self._armed)

    def finish(self, on_captured: Callable[[], None] | None = None) -> Recording:
        """Collect the armed recording's frames and commit its files; the camera is disarmed either way.

        `on_captured` runs once the last frame is in: while the files are still being written where the
        backend can (so the runner switches the drive off without waiting for the disk), else afterwards.
        It does not run when recording fails.
        """
        armed = self._require_armed()
        self._on_captured = on_captured
        try:
            recording = self._finish(armed)
            self._captured()
            return recording
        finally:
            self._armed = None
            self._on_captured = None

    def _captured(self) -> None:
        """Backends call this when the last frame is in, before their files are committed (it runs at most once)."""
        callback, self._on_captured = self._on_captured, None
        if callback is not None:
            callback()

    def disarm(self) -> None:
        """Drop an armed recording that will not be finished (an error between arm and finish)."""
        if self._armed is not None:
            armed, self._armed = self._armed, None
            self._disarm(armed)

    def _require_armed(self) -> ArmedRecording:
        if self._armed is None:
            raise CameraError(f"{self.describe()} has no armed recording", "call arm() first")
        return self._armed

    def _checked(self, duration_s: float, dest_stem: Path) -> Path:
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
        return dest_stem

    def _arm(self, armed: ArmedRecording) -> None:  # noqa: B027 (an optional hook: a no-op unless the subclass needs it)
        """Backend-specific preparation before the drive goes on; most backends need none."""

    def _trigger(self, armed: ArmedRecording) -> None:  # noqa: B027 (an optional hook: a no-op unless the subclass needs it)
        """Backend-specific start; backends that record in `_finish` need none."""

    def _finish(self, armed: ArmedRecording) -> Recording:
        """Record the armed recording whole (the default for backends without a separate trigger)."""
        return self._record(armed.duration_s, armed.dest_stem)

    def _disarm(self, armed: ArmedRecording) -> None:  # noqa: B027 (an optional hook: a no-op unless the subclass needs it)
        """Backend-specific release of an armed recording."""

    @abstractmethod
    def _open(self) -> None:
        """Backend-specific connection; raise CameraError if the camera cannot be used."""

    @abstractmethod
    def _close(self) -> None:
        """Backend-specific release."""

    @abstractmethod
    def _record(self, duration_s: float, dest_stem: Path) -> Recording:
        """Backend-specific recording; arguments are already validated."""
