"""A simulated camera: renders frames of a scene whose pose over time comes from a motion callback.

It knows nothing of robots: whoever builds it passes `motion(times_s) -> N×3 (x_px, y_px, heading_rad)`
and a renderer (normally `labrig.drivers.sim.scene.SceneRenderer`). The camera clock is continuous across
recordings; `motion` is always called with strictly increasing frame times, each time once, so a
stateful callback that integrates speed over time stays consistent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from labrig.drivers.camera.base import ArmedRecording, Camera, CameraError, CameraSettings, Recording, frame_count
from labrig.drivers.camera.writer import VideoFileWriter

SimClock = Literal["virtual", "realtime"]
MotionFn = Callable[[np.ndarray], np.ndarray]


class FrameRenderer(Protocol):
    """What the sim camera needs from a renderer: one uint8 H×W frame per pose."""

    def render(
        self, x_px: float, y_px: float, heading_rad: float = 0.0, t_s: float = 0.0,
        velocity_px_s: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray: ...


class SimCamera(Camera):
    """Renders `motion`'s poses through `renderer` into real video files, on a virtual or real-time clock.

    virtual (default): no waiting; the clock starts at 0, advances by each recording's frames and by
    `advance(dt)`. realtime: the clock is `time.monotonic()`, frames are paced to wall time and
    `advance(dt)` sleeps. `velocity_px_s` given to the renderer is (vx, vy) in px/s from the poses.
    Without a renderer, `labrig.drivers.sim.scene.SceneRenderer` with the default style at the camera's size.
    Armed with `start="sync"`, the first frame is taken `delay_s` after the trigger time given to `trigger()`
    (the generator's trigger on the shared clock), as a camera on a hardware trigger line would.
    """

    supports_sync = True

    def __init__(
        self,
        settings: CameraSettings,
        motion: MotionFn,
        renderer: FrameRenderer | None = None,
        clock: SimClock = "virtual",
    ) -> None:
        super().__init__()
        if clock not in ("virtual", "realtime"):
            raise CameraError(f"sim camera clock {clock!r} is unknown", "use 'virtual' or 'realtime'")
        self._settings = settings
        self._motion = motion
        self._renderer = renderer if renderer is not None else _default_renderer(settings)
        _check_renderer_size(self._renderer, settings)
        self.clock: SimClock = clock
        self._virtual_now_s = 0.0
        self._pending_fault: str | None = None

    @property
    def renderer(self) -> FrameRenderer:
        """What draws the frames (also used to feed another camera, e.g. a pylon emulation)."""
        return self._renderer

    @property
    def settings(self) -> CameraSettings:
        """The sim can do whatever it is asked, so the actual settings are the requested ones."""
        return self._settings

    def describe(self) -> str:
        s = self._settings
        return (
            f"sim camera {s.width}x{s.height} @ {s.fps:g} fps, {s.codec}, {self.clock} clock, "
            f"renderer {type(self._renderer).__name__}"
        )

    def now_s(self) -> float:
        """Current time on the camera clock (s)."""
        return self._virtual_now_s if self.clock == "virtual" else time.monotonic()

    def advance(self, dt_s: float) -> None:
        """Let `dt_s` seconds pass on the camera clock (a settle time): instant if virtual, a sleep if realtime."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise CameraError(f"cannot advance the camera clock by {dt_s!r} s", "give a non-negative number of seconds")
        if self.clock == "virtual":
            self._virtual_now_s += dt_s
        else:
            time.sleep(dt_s)

    def fail_next(self, reason: str) -> None:
        """Fault injection: the next `record` fails halfway with a CameraError mentioning `reason`."""
        self._pending_fault = reason

    def _open(self) -> None:
        """Nothing to connect to."""

    def _close(self) -> None:
        """Nothing to release."""

    def _finish(self, armed: ArmedRecording) -> Recording:
        if armed.start == "time":
            return self._record(armed.duration_s, armed.dest_stem)
        if armed.triggered_at_s is None:
            raise CameraError(f"{self.describe()} was armed for the generator's trigger but none arrived",
                              "check that the generator is in triggered burst mode and was triggered")
        return self._record(armed.duration_s, armed.dest_stem, start_s=armed.triggered_at_s + armed.delay_s)

    def _record(self, duration_s: float, dest_stem: Path, start_s: float | None = None) -> Recording:
        """Render the frames from `start_s` on the camera clock (default: now)."""
        n_frames = frame_count(duration_s, self._settings.fps)
        fault, self._pending_fault = self._pending_fault, None
        fail_at = n_frames // 2 if fault is not None else None
        writer = VideoFileWriter(dest_stem, self._settings, clock="virtual" if self.clock == "virtual" else "monotonic",
                                 on_frame=self._emit_frame)
        with writer:
            if self.clock == "virtual":
                self._render_virtual(writer, n_frames, fail_at, fault, start_s)
            else:
                self._render_realtime(writer, n_frames, fail_at, fault, start_s)
            return writer.commit(alongside=self._captured)

    def _render_virtual(self, writer: VideoFileWriter, n_frames: int, fail_at: int | None, fault: str | None,
                        start_s: float | None) -> None:
        start_s = self._virtual_now_s if start_s is None else start_s
        times = start_s + np.arange(n_frames) / self._settings.fps
        # The clock moves on even if rendering fails: the time was spent.
        self._virtual_now_s = max(self._virtual_now_s, start_s + n_frames / self._settings.fps)
        poses = self._poses(times)
        velocities = _velocities(poses, times)
        for i, t_s in enumerate(times):
            if i == fail_at:
                raise _injected(fault)
            x, y, heading = poses[i]
            writer.write(self._render(x, y, heading, float(t_s), velocities[i]), float(t_s))

    def _render_realtime(self, writer: VideoFileWriter, n_frames: int, fail_at: int | None, fault: str | None,
                         start_s: float | None) -> None:
        period_s = 1.0 / self._settings.fps
        start_s = time.monotonic() if start_s is None else start_s
        previous: tuple[float, np.ndarray] | None = None
        for i in range(n_frames):
            if i == fail_at:
                raise _injected(fault)
            delay = start_s + i * period_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            t_s = time.monotonic()
            pose = self._poses(np.array([t_s]))[0]
            # The first frame of a recording has no earlier frame to difference against.
            velocity = np.zeros(2) if previous is None else (pose[:2] - previous[1][:2]) / (t_s - previous[0])
            previous = (t_s, pose)
            writer.write(self._render(pose[0], pose[1], pose[2], t_s, velocity), t_s)

    def _poses(self, times_s: np.ndarray) -> np.ndarray:
        poses = np.asarray(self._motion(times_s), dtype=float)
        if poses.shape != (len(times_s), 3) or not np.all(np.isfinite(poses)):
            raise CameraError(
                f"motion callback returned {poses.shape} (finite: {bool(np.all(np.isfinite(poses)))}) for "
                f"{len(times_s)} times",
                "it must return a finite N×3 array of x_px, y_px, heading_rad",
            )
        return poses

    def _render(self, x: float, y: float, heading: float, t_s: float, velocity: np.ndarray) -> np.ndarray:
        return self._renderer.render(float(x), float(y), float(heading), t_s, (float(velocity[0]), float(velocity[1])))


def _default_renderer(settings: CameraSettings) -> FrameRenderer:
    from labrig.drivers.sim.scene import SceneRenderer, SceneStyle  # heavy (scipy); only when no renderer is given

    return SceneRenderer(SceneStyle(width=settings.width, height=settings.height))


def _check_renderer_size(renderer: FrameRenderer, settings: CameraSettings) -> None:
    """Fail at construction, not mid-sweep, if a renderer with a known style draws another frame size."""
    style = getattr(renderer, "style", None)
    size = (getattr(style, "width", None), getattr(style, "height", None))
    if None not in size and size != (settings.width, settings.height):
        raise CameraError(
            f"renderer draws {size[0]}x{size[1]} frames but the camera is {settings.width}x{settings.height}",
            "give the SceneStyle the camera's width and height",
        )


def _velocities(poses: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(vx, vy) in px/s at each frame by central differences (one-sided at the ends)."""
    if len(times_s) < 2:
        return np.zeros((len(times_s), 2))
    return np.gradient(poses[:, :2], times_s, axis=0)


def _injected(reason: str | None) -> CameraError:
    return CameraError(f"simulated camera fault: {reason}", "injected by fail_next(); the next recording works again")
