"""The generator's settings, grouped by subsystem, with the factory (*RST) values of the User's Guide.

Every group counts its own real changes (`version`), so the emulator learns that its output changed
without copying the whole state on every message.  `Settings.copy()` is what *SAV stores.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields

_MISSING = object()


class Tracked:
    """Counts assignments that really change a field (`version`); values must be immutable."""

    version: int

    def __setattr__(self, name: str, value: object) -> None:
        old = self.__dict__.get(name, _MISSING)
        if name != "version" and (old is _MISSING or old != value):
            object.__setattr__(self, "version", self.__dict__.get("version", 0) + 1)
        object.__setattr__(self, name, value)


@dataclass
class Source(Tracked):
    function: str = "SIN"
    frequency_hz: float = 1e3
    emf_vpp: float = 0.2        # open-circuit Vpp: 100 mVpp displayed into the default 50 Ω
    emf_offset_v: float = 0.0   # open-circuit offset
    unit: str = "VPP"
    range_auto: bool = True
    square_duty_pct: float = 50.0
    ramp_symmetry_pct: float = 100.0
    pulse_width_s: float = 100e-6
    pulse_edge_s: float = 5e-9
    pulse_hold: str = "WIDT"
    user_waveform: str = "EXP_RISE"
    mode: str = "CONT"  # the one active mode: CONT, AM, FM, PM, FSK, PWM, SWEEP or BURST


@dataclass
class Output(Tracked):
    on: bool = False
    load_ohm: float = 50.0
    polarity: str = "NORM"
    sync: bool = True
    trigger_out: bool = False
    trigger_out_slope: str = "POS"


@dataclass
class Modulation(Tracked):
    """One modulation subsystem (AM, FM, PM, FSK or PWM); `amount` is its depth/deviation/hop value."""

    amount: float
    internal_hz: float = 10.0
    shape: str = "SIN"
    source: str = "INT"
    amount2: float = 0.0  # PWM duty-cycle deviation (percent)


@dataclass
class Sweep(Tracked):
    start_hz: float = 100.0
    stop_hz: float = 1e3
    time_s: float = 1.0
    spacing: str = "LIN"
    marker: bool = False
    marker_hz: float = 500.0


@dataclass
class Burst(Tracked):
    mode: str = "TRIG"
    ncycles: float = 1.0  # math.inf for INFinity
    period_s: float = 10e-3
    phase: float = 0.0    # degrees
    gate_polarity: str = "NORM"


@dataclass
class Trigger(Tracked):
    source: str = "IMM"
    slope: str = "POS"
    delay_s: float = 0.0


@dataclass
class System(Tracked):
    angle_unit: str = "DEG"
    beeper: bool = True
    display: bool = True
    display_text: str = ""
    key_lock: bool = False
    byte_order: str = "NORM"


@dataclass
class Settings:
    """Everything *SAV stores, one tracked group per subsystem."""

    source: Source = field(default_factory=Source)
    output: Output = field(default_factory=Output)
    am: Modulation = field(default_factory=lambda: Modulation(amount=100.0, internal_hz=100.0))
    fm: Modulation = field(default_factory=lambda: Modulation(amount=100.0))
    pm: Modulation = field(default_factory=lambda: Modulation(amount=180.0))
    fsk: Modulation = field(default_factory=lambda: Modulation(amount=100.0))
    pwm: Modulation = field(default_factory=lambda: Modulation(amount=10e-6, amount2=1.0))
    sweep: Sweep = field(default_factory=Sweep)
    burst: Burst = field(default_factory=Burst)
    trigger: Trigger = field(default_factory=Trigger)
    system: System = field(default_factory=System)

    def version(self) -> int:
        """Sum of the groups' change counters: differs whenever any setting changed."""
        return sum(getattr(self, f.name).version for f in fields(self))

    def copy(self) -> Settings:
        return copy.deepcopy(self)
