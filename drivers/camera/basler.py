"""A Basler camera through pylon (`pypylon`, the optional extra `.[basler]`), set and read back via GenICam.

Frame rate, exposure, ROI (size and offset), pixel format (Mono8 or Mono12) and the trigger are written as
GenICam features and read back; a value the camera changed beyond its rounding raises CameraError.
Both feature-name generations are handled: SFNC 2.0 (`ExposureTime`, `AcquisitionFrameRate`, ace 2, boost)
and the older ones (`ExposureTimeAbs`, `AcquisitionFrameRateAbs`, ace classic, pylon's emulation).

Per frame the camera's frame counter (`BlockID`) and timestamp are kept in `<video>.frames.csv` beside the
video; a gap in the counter is a dropped frame, reported as a CameraWarning and visible in the timestamps.
Timestamps come from the camera's clock when it ticks (clock "camera"), else from the counter at the nominal
rate (clock "nominal": pylon's emulation reports 0). Mono8 recordings are videos in the bench's codec; Mono12
ones are 16-bit PNG sequences (`<stem>.frames/`), since the video codecs hold 8 bits.

With `start="sync"` the camera waits for a rising edge on `trigger_line` (wired to the generator's Trig Out)
and takes the first frame `delay_s` after it (`TriggerDelay`). `image_feed(times_s)`, if given, renders the
frames a pylon emulation (`PYLON_CAMEMU=1`) replays (`ImageFileMode`), e.g. the simulated robot of the sim bench.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import Field

from labrig.drivers.camera.base import (
    ArmedRecording,
    Camera,
    CameraError,
    CameraSettings,
    CameraWarning,
    Recording,
    frame_count,
)
from labrig.drivers.camera.writer import ImageSequenceWriter, VideoFileWriter

ImageFeed = Callable[[np.ndarray], Sequence[np.ndarray]]
#: Feature names, newest (SFNC 2.0) first.
EXPOSURE = ("ExposureTime", "ExposureTimeAbs")
FRAME_RATE = ("AcquisitionFrameRate", "AcquisitionFrameRateAbs")
RESULTING_RATE = ("ResultingFrameRate", "ResultingFrameRateAbs")
TRIGGER_DELAY = ("TriggerDelay", "TriggerDelayAbs")
#: The trigger that starts a whole recording: SFNC 2.0 cameras, then older ones.
START_SELECTORS = ("FrameBurstStart", "AcquisitionStart")
TICK_FREQUENCY = ("GevTimestampTickFrequency",)
USB_TICK_HZ = 1e9  # USB3 Vision cameras count nanoseconds
_REL_TOLERANCE = 0.01  # cameras round exposure and rate to their own increments


class BaslerSettings(CameraSettings):
    """The recording settings plus what a Basler camera is told through GenICam."""

    exposure_us: float = Field(2000.0, gt=0, le=1e7)
    pixel_format: Literal["Mono8", "Mono12"] = "Mono8"
    offset_x: int = Field(0, ge=0)
    offset_y: int = Field(0, ge=0)
    trigger_line: str = "Line1"


@dataclass(frozen=True)
class GrabbedFrame:
    """One frame as the camera delivered it."""

    image: np.ndarray
    block_id: int
    camera_ticks: int
    host_s: float


class BaslerCamera(Camera):
    """A Basler camera found by serial number (or the only one attached), behind the Camera interface."""

    supports_sync = True

    def __init__(self, serial: str | None, settings: BaslerSettings, *, image_feed: ImageFeed | None = None,
                 grab_timeout_s: float = 2.0) -> None:
        super().__init__()
        self.serial = serial
        self._requested = settings
        self._actual: BaslerSettings | None = None
        self._image_feed = image_feed
        self._grab_timeout_s = grab_timeout_s
        self._device: Any = None
        self._pylon: Any = None
        self._model = ""
        self._found_serial = ""
        self._feed_dir: Path | None = None

    @classmethod
    def bytes_per_frame(cls, settings: CameraSettings) -> float:
        if isinstance(settings, BaslerSettings) and settings.pixel_format == "Mono12":
            return 2.0 * settings.width * settings.height  # 16-bit PNG, at most uncompressed
        return super().bytes_per_frame(settings)

    @property
    def settings(self) -> BaslerSettings:
        """The read-back settings once open; before that, the requested ones."""
        return self._actual or self._requested

    def describe(self) -> str:
        if not self._model:
            return f"basler camera {self.serial or '(first found)'} (not open)"
        s = self.settings
        return (f"basler {self._model} serial {self._found_serial}, {s.width}x{s.height}+{s.offset_x}+{s.offset_y} "
                f"@ {s.fps:g} fps, {s.pixel_format}, exposure {s.exposure_us:g} µs")

    def details(self) -> dict[str, str]:
        s = self.settings
        return {"model": self._model or "?", "serial": self._found_serial or (self.serial or "?"),
                "settings": f"{s.width}x{s.height} at offset ({s.offset_x}, {s.offset_y}), {s.fps:g} fps, "
                            f"exposure {s.exposure_us:g} µs, {s.pixel_format}, sync trigger on {s.trigger_line}, "
                            f"{'16-bit PNG frames' if s.pixel_format == 'Mono12' else s.codec}"}

    # ---- open / close ---------------------------------------------------------------------
    def _open(self) -> None:
        pylon = _import_pylon()
        factory = pylon.TlFactory.GetInstance()
        devices = list(factory.EnumerateDevices())
        info = self._choose(devices)
        try:
            device = pylon.InstantCamera(factory.CreateDevice(info))
            device.Open()
        except Exception as err:  # noqa: BLE001 - pylon raises its own RuntimeException types
            raise CameraError(f"cannot open Basler camera {info.GetSerialNumber()} ({_one_line(err)})",
                              "close other programs using it (pylon Viewer), then replug it") from None
        self._pylon, self._device = pylon, device
        self._model, self._found_serial = info.GetModelName(), info.GetSerialNumber()
        try:
            self._configure()
            self._actual = self._read_back()
        except BaseException:
            self._close()
            raise

    def _choose(self, devices: list[Any]) -> Any:
        found = ", ".join(f"{d.GetModelName()} {d.GetSerialNumber()}" for d in devices) or "none"
        if self.serial is None:
            if len(devices) != 1:
                raise CameraError(f"camera.serial is not set and {len(devices)} Basler cameras are attached "
                                  f"(found: {found})", "set camera.serial in the bench file to one of them")
            return devices[0]
        for device in devices:
            if device.GetSerialNumber() == self.serial:
                return device
        raise CameraError(f"no Basler camera with serial {self.serial} (found: {found})",
                          "check the cable and power, or correct camera.serial in the bench file")

    def _close(self) -> None:
        if self._device is not None:
            try:
                if self._device.IsGrabbing():
                    self._device.StopGrabbing()
                self._device.Close()
            finally:
                self._device = None
        self._remove_feed()

    def _configure(self) -> None:
        want = self._requested
        self._set("PixelFormat", want.pixel_format)
        self._set("OffsetX", 0)
        self._set("OffsetY", 0)
        self._set("Width", want.width)
        self._set("Height", want.height)
        self._set("OffsetX", want.offset_x)
        self._set("OffsetY", want.offset_y)
        self._set_first(EXPOSURE, want.exposure_us)
        if self._node("AcquisitionFrameRateEnable") is not None:
            self._set("AcquisitionFrameRateEnable", True)
        self._set_first(FRAME_RATE, want.fps)
        self._set_start_trigger(False)
        if self._node("TriggerSelector") is not None:  # each frame is taken at the frame rate, untriggered
            self._set("TriggerSelector", "FrameStart")
            self._set("TriggerMode", "Off")

    def _read_back(self) -> BaslerSettings:
        want = self._requested
        got = {name: self._get(name) for name in ("PixelFormat", "Width", "Height", "OffsetX", "OffsetY")}
        exposure, fps = self._get_first(EXPOSURE), self._get_first(FRAME_RATE)
        resulting = self._get_first(RESULTING_RATE) if self._first_node(RESULTING_RATE) else fps
        expected = {"PixelFormat": want.pixel_format, "Width": want.width, "Height": want.height,
                    "OffsetX": want.offset_x, "OffsetY": want.offset_y}
        for name, value in expected.items():
            if got[name] != value:
                raise CameraError(f"Basler camera reads back {name} = {got[name]}, not the requested {value}",
                                  f"set camera.{_config_name(name)} to a value the camera supports")
        if not math.isclose(exposure, want.exposure_us, rel_tol=_REL_TOLERANCE):
            raise CameraError(f"Basler camera reads back an exposure of {exposure:g} µs, not {want.exposure_us:g}",
                              "set camera.exposure_us within the camera's range")
        too_long = exposure > 1e6 / want.fps  # no camera exposes longer than a frame period at that rate
        if too_long or not math.isclose(fps, want.fps, rel_tol=_REL_TOLERANCE) or \
                resulting < want.fps * (1 - _REL_TOLERANCE):
            raise CameraError(f"Basler camera runs at {min(fps, resulting):g} fps, not the requested {want.fps:g}",
                              "shorten camera.exposure_us, shrink the ROI, or lower camera.fps")
        return want.model_copy(update={"exposure_us": float(exposure), "fps": float(fps)})

    def _set_start_trigger(self, on: bool, delay_s: float = 0.0) -> None:
        """Switch the whole-recording start trigger (on the configured line, after `delay_s`) on or off."""
        if self._node("TriggerSelector") is None:
            if on:
                raise CameraError(f"{self.describe()} has no trigger", "set camera.start_on = 'time'")
            return
        selectors = self._device.TriggerSelector.Symbolics
        selector = next((name for name in START_SELECTORS if name in selectors), None)
        if selector is None:
            if on:
                raise CameraError(f"{self.describe()} has no recording start trigger ({', '.join(START_SELECTORS)})",
                                  "set camera.start_on = 'time'")
            return
        self._set("TriggerSelector", selector)
        self._set("TriggerMode", "On" if on else "Off")
        if on:
            self._set("TriggerSource", self._requested.trigger_line)
            self._set("TriggerActivation", "RisingEdge")
            self._set_first(TRIGGER_DELAY, delay_s * 1e6)

    # ---- recording ------------------------------------------------------------------------
    def _arm(self, armed: ArmedRecording) -> None:
        self._set_start_trigger(armed.start == "sync", armed.delay_s)
        if armed.start == "sync":
            self._start_grabbing(armed)  # waits in the camera for the edge on the trigger line

    def _trigger(self, armed: ArmedRecording) -> None:
        if armed.start == "time":
            self._start_grabbing(armed)

    def _start_grabbing(self, armed: ArmedRecording) -> None:
        n_frames = frame_count(armed.duration_s, self.settings.fps)
        if self._image_feed is not None:
            self._feed(n_frames)
        try:
            self._device.StartGrabbingMax(n_frames, self._pylon.GrabStrategy_OneByOne)
        except Exception as err:  # noqa: BLE001
            raise CameraError(f"{self.describe()} cannot start grabbing ({_one_line(err)})",
                              "close and reopen the camera") from None

    def _finish(self, armed: ArmedRecording) -> Recording:
        n_frames = frame_count(armed.duration_s, self.settings.fps)
        timeout_s = self._grab_timeout_s + (armed.delay_s if armed.start == "sync" else 0.0)
        try:
            frames = self._grab(n_frames, timeout_s)
        finally:
            self._stop_grabbing()
        self._captured()  # every frame is in memory: the drive may stop while the file is written
        return self._write(frames, armed.dest_stem)

    def _record(self, duration_s: float, dest_stem: Path) -> Recording:
        """One recording started now: the three phases back to back."""
        armed = ArmedRecording(duration_s, dest_stem, "time")
        self._arm(armed)
        self._trigger(armed)
        return self._finish(armed)

    def _disarm(self, armed: ArmedRecording) -> None:
        self._stop_grabbing()

    def _stop_grabbing(self) -> None:
        if self._device is not None and self._device.IsGrabbing():
            self._device.StopGrabbing()
        self._remove_feed()

    def _grab(self, n_frames: int, timeout_s: float) -> list[GrabbedFrame]:
        frames: list[GrabbedFrame] = []
        while len(frames) < n_frames:
            try:
                result = self._device.RetrieveResult(int(timeout_s * 1000), self._pylon.TimeoutHandling_Return)
            except Exception as err:  # noqa: BLE001
                raise CameraError(f"{self.describe()} failed while grabbing ({_one_line(err)})",
                                  "check the cable, then reopen the camera") from None
            if result is None or not result.IsValid():
                raise CameraError(f"{self.describe()} delivered no frame for {timeout_s:g} s "
                                  f"({len(frames)} of {n_frames})",
                                  "check the cable and, for start_on = 'sync', the trigger wiring")
            try:
                if not result.GrabSucceeded():
                    continue  # an incomplete frame counts as dropped: its BlockID leaves a gap
                frames.append(GrabbedFrame(np.array(result.Array), int(result.GetBlockID()),
                                           int(result.GetTimeStamp()), time.monotonic()))
            finally:
                result.Release()
        return frames

    def _write(self, frames: list[GrabbedFrame], dest_stem: Path) -> Recording:
        settings = self.settings
        times, clock = self._frame_times(frames)
        dropped = _dropped(frames)
        if dropped:
            warnings.warn(f"{self.describe()} dropped {dropped} frame(s) in {dest_stem.name} (frame counter gaps); "
                          "the timestamps show where", CameraWarning, stacklevel=3)
        kind = ImageSequenceWriter if settings.pixel_format == "Mono12" else VideoFileWriter
        with kind(dest_stem, settings, clock=clock, on_frame=self._emit_frame) as writer:
            for frame, t_s in zip(frames, times):
                writer.write(frame.image, t_s)
            writer.add_sidecar(".frames.csv", _counter_table(frames, times))
            return writer.commit().model_copy(update={"dropped_frames": dropped})

    def _frame_times(self, frames: list[GrabbedFrame]) -> tuple[list[float], Literal["camera", "nominal"]]:
        ticks = np.array([f.camera_ticks for f in frames], dtype=float)
        if len(ticks) > 1 and np.all(np.diff(ticks) > 0):
            node = self._first_node(TICK_FREQUENCY)
            per_s = float(self._get_first(TICK_FREQUENCY)) if node else USB_TICK_HZ
            return ((ticks - ticks[0]) / per_s).tolist(), "camera"
        blocks = np.array([f.block_id for f in frames], dtype=float)
        return ((blocks - blocks[0]) / self.settings.fps).tolist(), "nominal"

    def _feed(self, n_frames: int) -> None:
        """Render the frames an emulated camera replays, for the times it will take them."""
        assert self._image_feed is not None
        self._remove_feed()
        folder = Path(tempfile.mkdtemp(prefix="labrig-basler-feed-"))
        self._feed_dir = folder
        times = time.monotonic() + np.arange(n_frames) / self.settings.fps
        for index, image in enumerate(self._image_feed(times)):
            if not cv2.imwrite(str(folder / f"frame_{index:06d}.png"), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise CameraError(f"cannot write emulation frames to {folder}", "check free space in the temp folder")
        self._set("TestImageSelector", "Off")
        self._set("ImageFileMode", "On")
        self._set("ImageFilename", str(folder))

    def _remove_feed(self) -> None:
        if self._feed_dir is not None:
            shutil.rmtree(self._feed_dir, ignore_errors=True)
            self._feed_dir = None

    # ---- GenICam features -----------------------------------------------------------------
    def _node(self, name: str) -> Any:
        genicam = self._pylon.genicam
        node = self._device.GetNodeMap().GetNode(name)
        return node if node is not None and genicam.IsAvailable(node) else None

    def _first_node(self, names: tuple[str, ...]) -> str | None:
        return next((name for name in names if self._node(name) is not None), None)

    def _set(self, name: str, value: object) -> None:
        if self._node(name) is None:
            raise CameraError(f"{self.describe()} has no GenICam feature {name}",
                              "this camera model cannot do what the bench file asks; see docs/camera.md")
        try:
            getattr(self._device, name).Value = value
        except Exception as err:  # noqa: BLE001 - out of range, not writable now
            raise CameraError(f"{self.describe()} refused {name} = {value!r} ({_one_line(err)})",
                              f"set camera.{_config_name(name)} within the camera's range") from None

    def _set_first(self, names: tuple[str, ...], value: float) -> None:
        name = self._first_node(names)
        if name is None:
            raise CameraError(f"{self.describe()} has none of the features {', '.join(names)}",
                              "this camera model is not supported; see docs/camera.md")
        self._set(name, value)

    def _get(self, name: str) -> Any:
        return getattr(self._device, name).Value

    def _get_first(self, names: tuple[str, ...]) -> Any:
        name = self._first_node(names)
        if name is None:
            raise CameraError(f"{self.describe()} has none of the features {', '.join(names)}",
                              "this camera model is not supported; see docs/camera.md")
        return self._get(name)


def _import_pylon() -> Any:
    try:
        from pypylon import genicam, pylon
    except ImportError:
        raise CameraError("camera.backend = 'basler' needs pypylon, which is not installed",
                          "pip install -e '.[basler]'") from None
    pylon.genicam = genicam
    return pylon


def _dropped(frames: list[GrabbedFrame]) -> int:
    """Frames missing between the first and last counter values (a counter gap is a dropped frame)."""
    if len(frames) < 2:
        return 0
    blocks = [f.block_id for f in frames]
    return sum(max(0, b - a - 1) for a, b in zip(blocks[:-1], blocks[1:]))


def _counter_table(frames: list[GrabbedFrame], times: list[float]) -> str:
    lines = ["frame,block_id,camera_ticks,t_s,host_monotonic_s"]
    lines += [f"{i},{f.block_id},{f.camera_ticks},{t:.9f},{f.host_s:.6f}" for i, (f, t) in
              enumerate(zip(frames, times))]
    return "\n".join(lines) + "\n"


def _config_name(feature: str) -> str:
    return {"PixelFormat": "pixel_format", "Width": "width", "Height": "height", "OffsetX": "offset_x",
            "OffsetY": "offset_y", "TriggerSource": "trigger_line"}.get(feature, feature)


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())[:200]


__all__ = ["BaslerCamera", "BaslerSettings"]
