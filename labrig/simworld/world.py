"""The physical side of the sim bench: the emulated generator on loopback, the robot on the floor, the camera."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable, Iterable

import numpy as np

from labrig.bench_file import BenchConfig
from labrig.drivers.camera.base import CameraSettings
from labrig.drivers.camera.sim import SimCamera
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.links import serve
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle
from labrig.simworld.robot import SimRobot
from labrig.surroundings import Ask

#: Where the robot is put down, as a fraction of the frame width (it may walk either way).
START_FRACTION = 0.5


class SimWorld:
    """Generator emulator, robot and camera sharing one clock; the robot moves only while the output drives it.

    The robot's speed is read from the emulator's physical state (output on, sine, frequency and the real
    terminal voltage into the amplifier), never from what the runner meant to set; where the emulator says
    which fraction of a time span the output really carries the drive (bursts), the robot moves only then.
    It implements `labrig.surroundings.Surroundings`. A camera backend other than `sim` (a pylon emulation
    fed with this world's frames) runs in real time, so the world's clock is then real time too.
    """

    def __init__(self, bench: BenchConfig, robot: SimRobot, realtime: bool = False) -> None:
        realtime = realtime or bench.camera.backend != "sim"
        self.bench = bench
        self.robot = robot
        cam = bench.camera
        self._style = SceneStyle(width=cam.width, height=cam.height, px_per_mm=cam.px_per_mm,
                                 noise_sigma=bench.sim.noise_sigma if bench.sim else 0.0,
                                 seed=bench.sim.seed if bench.sim else 0)
        self.camera = SimCamera(CameraSettings(fps=cam.fps, width=cam.width, height=cam.height, codec=cam.codec),
                                motion=self._motion, renderer=SceneRenderer(self._style),
                                clock="realtime" if realtime else "virtual")
        self.emulator = Emulator33220A(attached_load_ohm=bench.amplifier.input_impedance_ohm,
                                       clock=self.camera.now_s)
        self.server = serve(self.emulator, bench.sim.link if bench.sim else "socket")
        self._lock = threading.Lock()
        self._visits: Counter[float] = Counter()
        self._seen_on_at: float | None = None
        self._x_px = cam.width * START_FRACTION
        self._y_px = cam.height * 0.5
        self._t_last = 0.0
        self.last_true_speed_mm_s: float | None = None
        self.repositions = 0

    # ---- lifecycle ------------------------------------------------------------------------
    def start(self) -> str:
        """Serve the emulator on loopback; returns its VISA resource string."""
        self.server.start()
        return self.server.resource

    def stop(self) -> None:
        self.server.stop()

    # ---- what the camera sees -------------------------------------------------------------
    def drive_speed_mm_s(self) -> float:
        """The robot's speed at the generator's actual state, in mm/s along +x (0 when not driven)."""
        snap = self.emulator.snapshot()
        if not snap.output_on or snap.function != "SIN":
            return 0.0
        amp = self.bench.amplifier
        pzt_volts = min(snap.terminal_vpp / 2 * amp.gain_v_per_v, amp.max_output_v_peak)
        freq = round(snap.frequency_hz, 3)
        if self._seen_on_at != snap.changed_at:
            self._seen_on_at = snap.changed_at
            self._visits[freq] += 1
        return self.robot.speed_mm_s(freq, pzt_volts, self._visits[freq])

    def _motion(self, times_s: np.ndarray) -> np.ndarray:
        with self._lock:
            snap = self.emulator.snapshot()
            speed = self.drive_speed_mm_s()
            self.last_true_speed_mm_s = speed
            px_s = speed * self.bench.camera.px_per_mm
            x = self._x_px + px_s * self._driven_time(np.asarray(times_s, dtype=float), snap.changed_at, speed)
            self._x_px = float(x[-1])
            self._t_last = float(times_s[-1])
            poses = np.column_stack([x, np.full_like(x, self._y_px), np.zeros_like(x)])
        return poses

    def _driven_time(self, times_s: np.ndarray, on_since: float, speed: float) -> np.ndarray:
        """Seconds the output carried the drive between the last pose and each of `times_s`."""
        if not speed:
            return np.zeros_like(times_s)
        carrying: Callable[[float, float], float] | None = getattr(self.emulator, "carrying", None)
        if carrying is None:  # an emulator without burst timing: driven from the last switch-on
            return np.clip(times_s - max(self._t_last, on_since), 0.0, None)
        edges = np.concatenate([[self._t_last], times_s])
        spans = [carrying(float(a), float(b)) * (b - a) if b > a else 0.0 for a, b in zip(edges[:-1], edges[1:])]
        return np.cumsum(spans)

    def render(self, times_s: np.ndarray) -> list[np.ndarray]:
        """Frames of the robot at `times_s` (strictly after any earlier call), for a camera fed by this world."""
        poses = self._motion(np.asarray(times_s, dtype=float))
        renderer = self.camera.renderer
        return [renderer.render(float(x), float(y), float(h), float(t)) for (x, y, h), t in zip(poses, times_s)]

    def seed_visits(self, visits: Counter[float]) -> None:
        """Start from the drives an earlier process already made (on resume), so repeats keep their scatter."""
        with self._lock:
            self._visits = Counter(visits)

    # ---- the operator's hands -------------------------------------------------------------
    def dot_x_px(self) -> float:
        return self._x_px

    def wait(self, seconds: float) -> None:
        self.camera.advance(seconds)

    def put_back(self, ask: Ask, message: str, always_ask: bool) -> None:
        """The sim bench's "operator" always puts the robot back; with `always_ask` it also asks the real one."""
        if always_ask:
            ask(message)
        self.reposition()

    @property
    def puts_back_unattended(self) -> bool:
        return True

    def true_speed_mm_s(self) -> float | None:
        return self.last_true_speed_mm_s

    def trigger_time_s(self) -> float | None:
        """Time of the emulator's last trigger on the shared clock (None before the first, or without a timeline)."""
        timeline = getattr(self.emulator, "timeline", None) or []
        times = [event.t for event in timeline if event.kind == "trigger"]
        return times[-1] if times else None

    def resume(self, earlier_freqs_hz: Iterable[float]) -> None:
        self.seed_visits(Counter(round(f, 3) for f in earlier_freqs_hz))

    def reposition(self) -> None:
        """Pick the robot up and put it back at the start (the sim bench does this itself)."""
        with self._lock:
            self._x_px = self.bench.camera.width * START_FRACTION
            self.repositions += 1
