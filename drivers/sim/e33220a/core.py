"""The emulator core every handler works on: settings, error queue, status registers, clock and drive log."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from labrig.drivers.sim.e33220a.parsing import ERROR_TEXT
from labrig.drivers.sim.e33220a.state import Settings
from labrig.drivers.sim.e33220a.timeline import DriveRecorder

SOURCE_IMPEDANCE_OHM = 50.0
ERROR_QUEUE_DEPTH = 20
STORAGE_LOCATIONS = 5  # *SAV/*RCL 0..4

# Standard Event Status register bits (IEEE 488.2) and Status Byte bits used by the 33220A.
ESR_OPC, ESR_QUERY, ESR_DEVICE, ESR_EXECUTION, ESR_COMMAND, ESR_POWER_ON = 1, 4, 8, 16, 32, 128
STB_ERROR_QUEUE, STB_QUESTIONABLE, STB_MAV, STB_ESB, STB_MSS = 4, 8, 16, 32, 64


def esr_bit_for(code: int) -> int:
    """The Standard Event bit an error sets: -1xx command, -2xx execution, -3xx/+xxx device, -4xx query."""
    if -199 <= code <= -100:
        return ESR_COMMAND
    if -299 <= code <= -200:
        return ESR_EXECUTION
    if -499 <= code <= -400:
        return ESR_QUERY
    return ESR_DEVICE


class ErrorQueue:
    """The 20-entry SCPI error queue; on overflow the last entry becomes -350."""

    def __init__(self) -> None:
        self.entries: list[tuple[int, str]] = []

    def push(self, code: int) -> None:
        if len(self.entries) >= ERROR_QUEUE_DEPTH:
            self.entries[-1] = (-350, ERROR_TEXT[-350])
        else:
            self.entries.append((code, ERROR_TEXT[code]))

    def pop(self) -> str:
        if not self.entries:
            return '+0,"No error"'
        code, text = self.entries.pop(0)
        return f'{code:+d},"{text}"'


class Core:
    """State shared by all subsystems; handlers receive it as `inst`."""

    state: Settings
    errors: ErrorQueue

    @property
    def identity(self) -> str:
        """The `*IDN?` reply; the emulator names its unit."""
        raise NotImplementedError

    def __init__(self, clock: Callable[[], float], attached_load_ohm: float) -> None:
        self.clock = clock
        self.sleep: Callable[[float], None] = time.sleep
        self.state = Settings()
        self.stored: dict[int, Settings] = {}
        self.stored_names: dict[int, str] = {i: f"STATE_{i}" if i else "AUTO_RECALL" for i in range(5)}
        self.auto_recall = False
        self.errors = ErrorQueue()  # the controlling client's queue (see Session)
        self.esr = ESR_POWER_ON
        self.ese = 0
        self.sre = 0
        self.psc = True
        self.questionable_event = 0
        self.questionable_enable = 0
        self.remote_state = "LOC"
        self.attached_load_ohm_value = attached_load_ohm
        self.recorder = DriveRecorder(clock())
        self.output_log: list[tuple[float, bool]] = []
        self.arb = ArbMemory()

    # ----- helpers for handlers ------------------------------------------------------------------

    def queue_error(self, code: int) -> None:
        self.errors.push(code)
        self.esr |= esr_bit_for(code)

    def clip(self, value: float, low: float, high: float) -> float:
        """Clip to [low, high] and queue -222 if that was needed, as the real unit does remotely."""
        if math.isnan(value):
            self.queue_error(-222)
            return low
        if value < low or value > high:
            self.queue_error(-222)
            return min(max(value, low), high)
        return value

    def display_factor(self) -> float:
        """Displayed level / open-circuit level for the present OUTP:LOAD setting (1 for INF)."""
        load = self.state.output.load_ohm
        return 1.0 if math.isinf(load) else load / (load + SOURCE_IMPEDANCE_OHM)

    def set_output(self, on: bool) -> None:
        """Open or close the output relay, logging the transition."""
        output = self.state.output
        if output.on is not on:
            output.on = on
            now = self.clock()
            self.output_log.append((now, on))
            self.recorder.event(now, "output_on" if on else "output_off")

    def status_byte(self) -> int:
        """*STB?: error queue, questionable summary, standard event summary and the master summary."""
        stb = STB_ERROR_QUEUE if self.errors.entries else 0
        if self.questionable_event & self.questionable_enable:
            stb |= STB_QUESTIONABLE
        if self.esr & self.ese:
            stb |= STB_ESB
        if stb & self.sre:
            stb |= STB_MSS
        return stb


#: Built-in arbitrary waveforms (always present, read-only) and their point counts.
BUILT_IN_ARBS = ("EXP_RISE", "EXP_FALL", "NEG_RAMP", "SINC", "CARDIAC")
NONVOLATILE_SLOTS = 4
MAX_ARB_POINTS = 65536


class ArbMemory:
    """Arbitrary waveform memory: VOLATILE, four non-volatile user waveforms, the built-ins."""

    def __init__(self) -> None:
        self.volatile: tuple[float, ...] | None = None
        self.user: dict[str, tuple[float, ...]] = {}

    def points(self, name: str) -> tuple[float, ...] | None:
        if name == "VOLATILE":
            return self.volatile
        if name in BUILT_IN_ARBS:
            return built_in_shape(name)
        return self.user.get(name)

    def catalog(self) -> list[str]:
        names = (["VOLATILE"] if self.volatile is not None else []) + list(BUILT_IN_ARBS)
        return names + sorted(self.user)


def built_in_shape(name: str, n: int = 1024) -> tuple[float, ...]:
    """The built-in arbitrary waveforms, normalised to ±1 (point count: see docs/instruments.md)."""
    xs = [i / (n - 1) for i in range(n)]
    if name == "EXP_RISE":
        ys = [1 - math.exp(-5 * x) for x in xs]
    elif name == "EXP_FALL":
        ys = [math.exp(-5 * x) for x in xs]
    elif name == "NEG_RAMP":
        ys = [1 - x for x in xs]
    elif name == "SINC":
        ys = [math.sin(u) / u if u else 1.0 for u in (20 * math.pi * (x - 0.5) for x in xs)]
    else:  # CARDIAC: P wave, QRS complex and T wave as Gaussian bumps
        bumps = ((0.2, 0.025, 0.15), (0.37, 0.008, -0.15), (0.4, 0.01, 1.0), (0.43, 0.008, -0.25),
                 (0.65, 0.04, 0.3))
        ys = [sum(a * math.exp(-((x - c) / w) ** 2) for c, w, a in bumps) for x in xs]
    low, high = min(ys), max(ys)
    return tuple(2 * (y - low) / (high - low) - 1 for y in ys)
