"""Driver for the Agilent (Keysight) 33220A 20 MHz function generator, built for driving a PZT safely.

Every value is checked against the unit's real limits (which depend on the `OUTP:LOAD` setting and the
offset) and an optional caller ceiling BEFORE it is sent, then the error queue is drained and the value is
read back.  `APPL:SIN` is never used: it switches the output on.  `safe_off()` never raises.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict

from labrig.drivers.controls import Control, in_range, keywords, on_off, parse_bool, parse_count, parse_word
from labrig.drivers.errors import BadReply, LimitExceeded, ReadbackMismatch, WrongInstrument
from labrig.drivers.scpi import RetryPolicy, SCPIConnection, reply_bool, reply_float

log = logging.getLogger("labrig.drivers.agilent33220a")

MODEL = "33220A"
MANUFACTURERS = ("agilent technologies", "keysight technologies")
SOURCE_IMPEDANCE_OHM = 50.0
MIN_EMF_VPP = 0.02     # 10 mVpp into 50 Ω, 20 mVpp open circuit
MAX_EMF_VPP = 20.0     # 10 Vpp into 50 Ω, 20 Vpp open circuit
MAX_EMF_PEAK_V = 10.0  # |offset| + Vpp/2 open circuit: 5 V into 50 Ω, 10 V into high-Z
LOAD_RANGE_OHM = (1.0, 10_000.0)
INF_THRESHOLD = 9.0e37  # OUTP:LOAD? answers 9.9E+37 for INF
#: Vpp range over every load setting, checked before the load is even known.
ANY_LOAD_AMPLITUDE_RANGE_VPP = (MIN_EMF_VPP * LOAD_RANGE_OHM[0] / (LOAD_RANGE_OHM[0] + SOURCE_IMPEDANCE_OHM),
                                MAX_EMF_VPP)

#: Short function name -> (long form, frequency range in Hz) from the 33220A specifications.
FUNCTIONS: dict[str, tuple[str, tuple[float, float]]] = {
    "SIN": ("SINUSOID", (1e-6, 20e6)),
    "SQU": ("SQUARE", (1e-6, 20e6)),
    "RAMP": ("RAMP", (1e-6, 200e3)),
    "PULS": ("PULSE", (500e-6, 5e6)),
    "NOIS": ("NOISE", (1e-6, 20e6)),
    "DC": ("DC", (1e-6, 20e6)),
    "USER": ("USER", (1e-6, 6e6)),
}
AMPLITUDE_UNITS = ("VPP", "VRMS", "DBM")

MAX_BURST_CYCLES = 50_000
BURST_PERIOD_RANGE_S = (1e-6, 500.0)
MAX_TRIGGER_DELAY_S = 85.0

#: What each kind of setting can change on the unit: its cached read-backs are dropped before it is sent.
AFFECTS: dict[str, tuple[str, ...]] = {
    "function": ("function", "offset"),  # a function change can adjust the offset (-221)
    "frequency": (),
    "unit": ("unit", "amplitude"),
    "amplitude": ("amplitude",),
    "offset": ("offset",),
    "load": ("load", "amplitude", "offset"),  # displayed levels rescale with the load
    "output": ("output",),
}

# Read-back tolerances: 1 µHz frequency resolution, 4-digit amplitude and offset.
FREQUENCY_TOLERANCE = dict(rel_tol=1e-12, abs_tol=1.01e-6)
LEVEL_TOLERANCE = dict(rel_tol=5e-4, abs_tol=1e-4)
LOAD_TOLERANCE = dict(rel_tol=1e-6, abs_tol=1e-6)


class GeneratorIdentity(BaseModel):
    """The four `*IDN?` fields of a generator."""

    model_config = ConfigDict(frozen=True)

    manufacturer: str
    model: str
    serial: str
    firmware: str

    @classmethod
    def parse(cls, reply: str) -> GeneratorIdentity:
        """Parse `Agilent Technologies,33220A,<serial>,<firmware>`; BadReply if it has not four fields."""
        fields = [field.strip() for field in reply.strip().split(",")]
        if len(fields) != 4 or not all(fields[:2]):
            raise BadReply(
                f"the reply to '*IDN?' ({reply[:60]!r}) is not a manufacturer,model,serial,firmware identity",
                "check that the resource points at a SCPI instrument and that nothing else talks to it",
            )
        return cls(manufacturer=fields[0], model=fields[1], serial=fields[2], firmware=fields[3])

    def __str__(self) -> str:
        return f"{self.manufacturer} {self.model} (serial {self.serial}, firmware {self.firmware})"


@dataclass(frozen=True)
class SineReadback:
    """What the generator reports after `configure_sine`: the values it really holds."""

    frequency_hz: float
    amplitude_vpp: float
    offset_v: float


def amplitude_range_vpp(load_ohm: float) -> tuple[float, float]:
    """Allowed displayed Vpp for a load setting (10 mVpp–10 Vpp at 50 Ω, 20 mVpp–20 Vpp at INF)."""
    factor = _display_factor(load_ohm)
    return MIN_EMF_VPP * factor, MAX_EMF_VPP * factor


def max_level_v(load_ohm: float) -> float:
    """Vmax of |offset| + Vpp/2 for a load setting (5 V at 50 Ω, 10 V at INF)."""
    return MAX_EMF_PEAK_V * _display_factor(load_ohm)


def _display_factor(load_ohm: float) -> float:
    return 1.0 if math.isinf(load_ohm) else load_ohm / (load_ohm + SOURCE_IMPEDANCE_OHM)


def _check_ceiling(vpp: float, offset_v: float, max_vpp: float | None) -> None:
    """The bench ceiling: Vpp ≤ max_vpp and the peak |offset| + Vpp/2 ≤ max_vpp/2."""
    if max_vpp is None:
        return
    if vpp > max_vpp or abs(offset_v) + vpp / 2 > max_vpp / 2 * (1 + 1e-12):
        peak = f" (peak {abs(offset_v) + vpp / 2:g} V with the offset)" if offset_v else ""
        raise LimitExceeded(
            f"generator amplitude {vpp:g} Vpp{peak} exceeds the bench ceiling of {max_vpp:g} Vpp",
            "lower the drive voltage or check the amplifier gain in the bench file; the output was not changed",
        )


class Readbacks:
    """Values last read back from the unit; every setting drops what it can change (`AFFECTS`)."""

    def __init__(self) -> None:
        self._values: dict[str, object] = {}

    def _get(self, key: str, read: Callable[[], object]) -> object:
        """The cached value of `key`, reading it from the unit first if unknown."""
        if key not in self._values:
            read()
        return self._values[key]

    def number(self, key: str, read: Callable[[], object]) -> float:
        """A cached numeric readback (load, offset, amplitude); a non-number here is a driver bug, never sent on."""
        value = self._get(key, read)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"readback {key!r} is {value!r}, not a number")
        return float(value)

    def text(self, key: str, read: Callable[[], object]) -> str:
        """A cached word readback (function, unit)."""
        value = self._get(key, read)
        if not isinstance(value, str):
            raise TypeError(f"readback {key!r} is {value!r}, not a word")
        return value

    def peek(self, key: str) -> object | None:
        return self._values.get(key)

    def store(self, key: str, value: object) -> None:
        self._values[key] = value

    def forget(self, setting: str, *also: str) -> None:
        for key in (*AFFECTS.get(setting, (setting,)), *also):
            self._values.pop(key, None)

    def clear(self) -> None:
        self._values.clear()


def _check_sine_alone(freq_hz: float, vpp: float, offset_v: float, max_vpp: float | None) -> None:
    """The sine checks that need no load: frequency range, finite offset, bench ceiling, any-load Vpp range."""
    low, high = FUNCTIONS["SIN"][1]
    Agilent33220A._check_range("frequency", freq_hz, low, high, "Hz", "for a sine")
    if not math.isfinite(offset_v):
        raise LimitExceeded(f"offset {offset_v} V is not a finite number", "give the offset in volts")
    _check_ceiling(vpp, offset_v, max_vpp)
    Agilent33220A._check_range("amplitude", vpp, *ANY_LOAD_AMPLITUDE_RANGE_VPP, "Vpp", "on a 33220A")


def _fmt(value: float) -> str:
    """A number as sent on the wire: enough digits for 1 µHz at 20 MHz, no trailing noise."""
    return format(value, ".15g")


def _load_text(ohms: float) -> str:
    return "INF" if math.isinf(ohms) else f"{ohms:g} Ω"


class Agilent33220A:
    """An Agilent/Keysight 33220A on an SCPI link; build it with `Agilent33220A.open(resource)`."""

    def __init__(self, connection: SCPIConnection, *, max_vpp: float | None = None) -> None:
        if max_vpp is not None and not (math.isfinite(max_vpp) and max_vpp > 0):
            raise LimitExceeded(f"max_vpp must be a positive number of volts, got {max_vpp}",
                                "give the bench's generator ceiling in Vpp, or None for no ceiling")
        self._conn = connection
        self.max_vpp = max_vpp
        self.expected_load_ohm: float | None = None
        self._readbacks = Readbacks()
        idn = connection.idn if connection.idn is not None else connection.connect()
        self._identity = GeneratorIdentity.parse(idn)
        manufacturer = self._identity.manufacturer.lower()
        if self._identity.model.upper() != MODEL or not manufacturer.startswith(MANUFACTURERS):
            raise WrongInstrument(
                f"{connection.name} is a {self._identity.manufacturer} {self._identity.model}, not an "
                f"Agilent/Keysight {MODEL}",
                "point the bench file at the 33220A's resource string or use the driver for this model",
            )

    @classmethod
    def open(
        cls,
        resource: str,
        timeout_s: float = 2.0,
        *,
        max_vpp: float | None = None,
        backend: str = "@py",
        retry: RetryPolicy | None = None,
    ) -> Agilent33220A:
        """Connect to `resource` (e.g. `TCPIP0::10.0.0.5::5025::SOCKET`), check it is a 33220A, send nothing else."""
        connection = SCPIConnection.open(resource, timeout_s, backend=backend, retry=retry)
        try:
            return cls(connection, max_vpp=max_vpp)
        except BaseException:
            connection.close()
            raise

    # ----- identity and lifecycle ----------------------------------------------------------------

    @property
    def identity(self) -> GeneratorIdentity:
        """Manufacturer, model, serial and firmware from `*IDN?`."""
        return self._identity

    @property
    def connection(self) -> SCPIConnection:
        """The SCPI link (for protocol logs and raw queries)."""
        return self._conn

    def __enter__(self) -> Agilent33220A:
        return self

    def __exit__(self, *exc: object) -> None:
        self.safe_off()
        self.close()

    def close(self) -> None:
        """Close the link; sends nothing, so the output stays as it is (call `safe_off()` first)."""
        self._conn.close()

    def reset(self) -> None:
        """`*RST`: factory state (sine, 1 kHz, 100 mVpp, output off); the error queue survives it."""
        self._readbacks.clear()
        self._conn.write("*RST")

    def clear(self) -> None:
        """`*CLS`: empty the error queue and the status registers."""
        self._conn.write("*CLS")

    def local(self) -> None:
        """Return the front panel to the operator (`SYST:COMM:RLST LOC`; on GPIB use VISA GTL instead)."""
        self._conn.write("SYST:COMM:RLST LOC")

    # ----- safe state ----------------------------------------------------------------------------

    def prepare_safe(self, load_ohm: float) -> None:
        """Known safe state: *CLS, *RST, output off, load, sine, Vpp unit, zero offset, each checked."""
        self._check_load(load_ohm)
        self.expected_load_ohm = None
        self.clear()
        self.reset()
        self.output_off()
        self.set_output_load(load_ohm)
        self.set_function("SIN")
        self.set_amplitude_unit("VPP")
        self.set_offset(0.0)
        self.expected_load_ohm = load_ohm

    def safe_off(self) -> bool:
        """Switch the output off however broken the link is; never raises; True if OFF was read back.

        `OUTP OFF` goes out even on a link that fails its `*IDN?` probe (re-opened once if the send fails);
        if the read-back still says ON (the first send was lost on a dead socket) it is sent once more.
        """
        for attempt in (1, 2):
            try:
                self._conn.send_urgent("OUTP OFF")
            except Exception as exc:  # cleanup path: log, never raise
                log.warning("safe_off on %s could not send OUTP OFF: %s", self._conn.name, exc)
                break
            try:
                on = self._conn.query_bool("OUTP?")
            except Exception as exc:
                log.warning("safe_off on %s: OUTP OFF sent but not confirmed: %s", self._conn.name, exc)
                continue
            self._readbacks.store("output", on)
            if not on:
                self._discard_errors()
                return True
            log.error("%s still reports its output ON after OUTP OFF (attempt %d)", self._conn.name, attempt)
        self._readbacks.clear()
        return False

    def _discard_errors(self) -> None:
        try:
            queued = self._conn.drain_errors()
        except Exception as exc:
            log.warning("could not read the error queue of %s after OUTP OFF: %s", self._conn.name, exc)
            return
        if queued:
            log.warning("%s had queued errors at safe_off: %s", self._conn.name, queued)

    # ----- function and frequency ----------------------------------------------------------------

    def set_function(self, name: str) -> None:
        """Set the waveform (SIN, SQU, RAMP, PULS, NOIS, DC, USER, short or long form)."""
        short = self._function_name(name)
        self._set("function", f"FUNC {short}")
        actual = self.function()
        if actual != short:
            raise ReadbackMismatch(
                f"function read back as {actual} after setting {short}",
                "the instrument did not take the function; check its front panel and error queue",
            )

    def function(self) -> str:
        """The present waveform, short form (`FUNC?`)."""
        actual = self._conn.query("FUNC?").strip().upper()
        self._readbacks.store("function", actual)
        return actual

    def set_frequency(self, hz: float) -> float:
        """Set the frequency in Hz after checking the function's range; returns the value read back."""
        function = self._readbacks.text("function", self.function)
        low, high = FUNCTIONS.get(function, FUNCTIONS["SIN"])[1]
        self._check_range("frequency", hz, low, high, "Hz", f"for the {function} function")
        self._set("frequency", f"FREQ {_fmt(hz)}")
        actual = self.frequency()
        self._check_readback("frequency", hz, actual, "Hz", FREQUENCY_TOLERANCE)
        return actual

    def frequency(self) -> float:
        """The present frequency in Hz (`FREQ?`)."""
        return self._conn.query_float("FREQ?")

    # ----- amplitude and offset ------------------------------------------------------------------

    def set_amplitude_unit(self, unit: Literal["VPP", "VRMS", "DBM"] | str = "VPP") -> None:
        """Set `VOLT:UNIT`; this driver's amplitudes are in Vpp, so it switches back to VPP when needed."""
        word = unit.upper()
        if word not in AMPLITUDE_UNITS:
            raise LimitExceeded(f"amplitude unit {word!r} is not one of {', '.join(AMPLITUDE_UNITS)}",
                                "use VPP")
        if word == "DBM" and math.isinf(self._readbacks.number("load", self.output_load)):
            raise LimitExceeded("the dBm unit needs a finite OUTP:LOAD, but the load is INF",
                                "use VPP, or set a finite output load first")
        self._set("unit", f"VOLT:UNIT {word}")
        actual = self.amplitude_unit()
        if actual != word:
            raise ReadbackMismatch(f"amplitude unit read back as {actual} after setting {word}",
                                   "check the instrument's error queue and front panel")

    def amplitude_unit(self) -> str:
        """The present amplitude unit (`VOLT:UNIT?`)."""
        unit = self._conn.query("VOLT:UNIT?").strip().upper()
        self._readbacks.store("unit", unit)
        return unit

    def set_amplitude(self, vpp: float) -> float:
        """Set the amplitude in Vpp (as displayed for the load setting); returns the value read back."""
        self._check_ceiling(vpp, 0.0)
        self._check_range("amplitude", vpp, *ANY_LOAD_AMPLITUDE_RANGE_VPP, "Vpp", "on a 33220A")
        load = self._readbacks.number("load", self.output_load)
        offset = self._readbacks.number("offset", self.offset)
        self._check_amplitude(vpp, offset, load)
        self._check_ceiling(vpp, offset)
        self._ensure_vpp_unit()
        self._set("amplitude", f"VOLT {_fmt(vpp)}")
        actual = self.amplitude()
        self._check_readback("amplitude", vpp, actual, "Vpp", LEVEL_TOLERANCE)
        return actual

    def amplitude(self) -> float:
        """The present amplitude in the present unit (Vpp after `prepare_safe`) (`VOLT?`)."""
        value = self._conn.query_float("VOLT?")
        if self._readbacks.peek("unit") == "VPP":
            self._readbacks.store("amplitude", value)
        return value

    def set_offset(self, volts: float) -> float:
        """Set the DC offset in V (as displayed for the load setting); returns the value read back."""
        if not math.isfinite(volts):
            raise LimitExceeded(f"offset {volts} V is not a finite number", "give the offset in volts")
        load = self._readbacks.number("load", self.output_load)
        if volts != 0.0:  # |0| + Vpp/2 <= Vmax holds for every amplitude the unit accepts
            self._ensure_vpp_unit()
            vpp = self._readbacks.number("amplitude", self.amplitude)
            self._check_amplitude(vpp, volts, load)
            self._check_ceiling(vpp, volts)
        self._set("offset", f"VOLT:OFFS {_fmt(volts)}")
        actual = self.offset()
        self._check_readback("offset", volts, actual, "V", LEVEL_TOLERANCE)
        return actual

    def offset(self) -> float:
        """The present DC offset in V (`VOLT:OFFS?`)."""
        value = self._conn.query_float("VOLT:OFFS?")
        self._readbacks.store("offset", value)
        return value

    @staticmethod
    def validate_sine(freq_hz: float, vpp: float, offset_v: float = 0.0, *, load_ohm: float,
                      max_vpp: float | None = None) -> None:
        """Raise LimitExceeded unless the 33220A can output this sine into `load_ohm` within `max_vpp`.

        Needs no instrument, so a whole sweep plan can be checked before anything is opened.
        """
        _check_sine_alone(freq_hz, vpp, offset_v, max_vpp)
        Agilent33220A._check_load(load_ohm)
        Agilent33220A._check_amplitude(vpp, offset_v, load_ohm)

    def configure_sine(self, freq_hz: float, vpp: float, offset_v: float = 0.0) -> SineReadback:
        """Set a sine of `freq_hz`, `vpp` and `offset_v`; everything is checked before anything is set."""
        _check_sine_alone(freq_hz, vpp, offset_v, self.max_vpp)  # before the load is even read
        load = self._readbacks.number("load", self.output_load)
        self.validate_sine(freq_hz, vpp, offset_v, load_ohm=load, max_vpp=self.max_vpp)
        if self._readbacks.peek("function") != "SIN":
            self.set_function("SIN")
        frequency = self.set_frequency(freq_hz)
        present_offset = self._readbacks.number("offset", self.offset)
        # Order the two so that the intermediate state is legal too (else the unit would clip it).
        if abs(offset_v) < abs(present_offset):
            offset = self._level("offset", offset_v, self.set_offset)
            amplitude = self._level("amplitude", vpp, self.set_amplitude)
        else:
            amplitude = self._level("amplitude", vpp, self.set_amplitude)
            offset = self._level("offset", offset_v, self.set_offset)
        return SineReadback(frequency_hz=frequency, amplitude_vpp=amplitude, offset_v=offset)

    def _level(self, key: str, wanted: float, setter: Callable[[float], float]) -> float:
        """Set a level unless the unit already holds it: the value read back after the last setting that can
        change it equals `wanted` (a fresh read before `OUTP ON` catches a front-panel change meanwhile)."""
        held = self._readbacks.peek(key)
        if isinstance(held, float) and math.isclose(held, wanted, **LEVEL_TOLERANCE) and (
                key != "amplitude" or self._readbacks.peek("unit") == "VPP"):
            return held
        return setter(wanted)

    # ----- output ----------------------------------------------------------------------------------

    def set_output_load(self, ohms: float) -> float:
        """Tell the unit the load it drives (1 Ω–10 kΩ or math.inf) and verify it with `OUTP:LOAD?`."""
        self._check_load(ohms)
        dbm_dropped = ("unit",) if math.isinf(ohms) and self._readbacks.peek("unit") == "DBM" else ()
        self._set("load", "OUTP:LOAD INF" if math.isinf(ohms) else f"OUTP:LOAD {_fmt(ohms)}", *dbm_dropped)
        actual = self.output_load()
        same = math.isinf(actual) if math.isinf(ohms) else math.isclose(actual, ohms, **LOAD_TOLERANCE)
        if not same:
            raise ReadbackMismatch(
                f"output load read back as {_load_text(actual)} after setting {_load_text(ohms)}",
                "the displayed amplitude would be wrong; check the instrument before switching on",
            )
        return actual

    def output_load(self) -> float:
        """The `OUTP:LOAD` setting in Ω, math.inf for INF (the unit answers 9.9E+37)."""
        return self._store_load(self._conn.query_float("OUTP:LOAD?"))

    def _store_load(self, value: float) -> float:
        """An `OUTP:LOAD?` reply in Ω (math.inf for the unit's 9.9E+37), kept as the load read-back."""
        load = math.inf if value >= INF_THRESHOLD else value
        self._readbacks.store("load", load)
        return load

    def output_on(self) -> None:
        """Switch the output on after re-reading the load, amplitude and offset against the limits."""
        self._preflight()
        self._set("output", "OUTP ON")
        if not self.output_is_on():
            raise ReadbackMismatch("the output still reads OFF after OUTP ON",
                                   "check the instrument's front panel and error queue")

    def output_off(self) -> None:
        """Switch the output off and confirm it; raises on failure (use `safe_off()` in cleanup paths)."""
        self._set("output", "OUTP OFF")
        if self.output_is_on():
            raise ReadbackMismatch("the output still reads ON after OUTP OFF",
                                   "switch the generator off at the front panel now")

    def output_is_on(self) -> bool:
        """True if the output relay is closed (`OUTP?`)."""
        on = self._conn.query_bool("OUTP?")
        self._readbacks.store("output", on)
        return on

    # ----- drive–camera synchronisation: Sync output, bursts and triggers --------------------------

    sync_output = Control("OUTP:SYNC?", "OUTP:SYNC %s", "Front-panel Sync connector on/off (bool).",
                          on_off("the Sync output"), parse_bool)
    trigger_output = Control("OUTP:TRIG?", "OUTP:TRIG %s", "Rear-panel trigger out on/off (bool).",
                             on_off("the trigger output"), parse_bool)
    burst_enabled = Control("BURS:STAT?", "BURS:STAT %s", "Burst mode on/off (bool).",
                            on_off("the burst state"), parse_bool)
    burst_mode = Control("BURS:MODE?", "BURS:MODE %s", "TRIG (N cycles per trigger) or GAT (while Trig In is active).",
                         keywords("burst mode", ("TRIG", "TRIGGERED"), ("GAT", "GATED")), parse_word)
    burst_cycles = Control("BURS:NCYC?", "BURS:NCYC %s", "Cycles per burst, 1–50 000 or math.inf.",
                           in_range("burst count", 1, MAX_BURST_CYCLES, integer=True, allow_inf=True), parse_count)
    burst_period_s = Control("BURS:INT:PER?", "BURS:INT:PER %s", "Period of internally triggered bursts (s).",
                             in_range("burst period", *BURST_PERIOD_RANGE_S, " s"), float)
    burst_phase_deg = Control("BURS:PHAS?", "BURS:PHAS %s", "Start phase of each burst in degrees (UNIT:ANGL DEG).",
                              in_range("burst phase", -360.0, 360.0, "°"), float)
    gate_polarity = Control("BURS:GATE:POL?", "BURS:GATE:POL %s", "NORM (gate true-high) or INV (true-low).",
                            keywords("gate polarity", ("NORM", "NORMAL"), ("INV", "INVERTED")), parse_word)
    trigger_source = Control("TRIG:SOUR?", "TRIG:SOUR %s", "IMM (internal), EXT (rear Trig In) or BUS (*TRG).",
                             keywords("trigger source", ("IMM", "IMMEDIATE"), ("EXT", "EXTERNAL"), ("BUS", "BUS")),
                             parse_word)
    trigger_slope = Control("TRIG:SLOP?", "TRIG:SLOP %s", "Edge of Trig In that triggers: POS or NEG.",
                            keywords("trigger slope", ("POS", "POSITIVE"), ("NEG", "NEGATIVE")), parse_word)
    trigger_delay_s = Control("TRIG:DEL?", "TRIG:DEL %s", "Delay from trigger to burst start, 0–85 s.",
                              in_range("trigger delay", 0.0, MAX_TRIGGER_DELAY_S, " s"), float)

    def configure_burst(self, cycles: float = 1, *, mode: str = "TRIG", trigger: str = "BUS",
                        period_s: float | None = None, phase_deg: float = 0.0, delay_s: float = 0.0,
                        sync: bool = True) -> None:
        """Set up an N-cycle (`mode="TRIG"`) or gated (`"GAT"`) burst of the present sine and enable it.

        Every value is validated before anything is sent; the configuration ends with `*OPC?`, so the
        unit has taken all of it when this returns.  With `trigger="BUS"` call `trigger()` for each burst.
        """
        plan = self._burst_plan(cycles, mode, trigger, period_s, phase_deg, delay_s, sync)
        self._conn.write("UNIT:ANGL DEG")
        for control, text in plan:
            self._set(control.key, control.set_cmd % text)
        self._set(Agilent33220A.burst_enabled.key, "BURS:STAT ON")
        self.wait_complete()

    def _burst_plan(self, cycles: float, mode: str, trigger: str, period_s: float | None, phase_deg: float,
                    delay_s: float, sync: bool) -> list[tuple[Control, str]]:
        """The (control, wire text) pairs of a burst set-up, all checked; LimitExceeded if any is wrong."""
        cls = Agilent33220A
        wanted = ((cls.trigger_source, trigger), (cls.burst_mode, mode), (cls.burst_cycles, cycles),
                  (cls.burst_phase_deg, phase_deg), (cls.trigger_delay_s, delay_s), (cls.sync_output, sync))
        plan = [(control, control.check(value)) for control, value in wanted]
        source, shape = plan[0][1], plan[1][1]
        if shape == "TRIG" and source == "IMM":
            if period_s is None:
                raise LimitExceeded("an internally triggered burst needs period_s",
                                    "give the burst period, or use trigger='BUS' or 'EXT'; nothing was sent")
            if math.isinf(float(cycles)):
                raise LimitExceeded("an endless burst (cycles=math.inf) cannot be triggered internally",
                                    "use trigger='BUS' or 'EXT'; nothing was sent")
            plan.append((cls.burst_period_s, cls.burst_period_s.check(period_s)))
            minimum = float(cycles) / self.frequency() + 200e-9
            if period_s < minimum:
                raise LimitExceeded(f"burst period {period_s:g} s is shorter than {cycles:g} cycles need "
                                    f"({minimum:g} s at the present frequency)",
                                    "lengthen the period or send fewer cycles; nothing was sent")
        return plan

    def burst_off(self) -> None:
        """Back to continuous output (`BURS:STAT OFF`), synchronised with `*OPC?`."""
        self._set(Agilent33220A.burst_enabled.key, "BURS:STAT OFF")
        self.wait_complete()

    def trigger(self) -> None:
        """`*TRG`: start one burst (trigger source BUS); SCPIError -211 if the unit ignored it."""
        self._conn.write("*TRG")

    def wait_complete(self) -> None:
        """`*OPC?`: returns once the unit has finished every pending operation (e.g. a burst under way)."""
        reply = self._conn.query_int("*OPC?")
        if reply != 1:
            raise BadReply(f"the unit answered {reply} to '*OPC?' instead of 1",
                           "check that the resource is the right instrument, then retry")

    def _preflight(self) -> None:
        """Fresh read-backs before OUTP ON, in one round trip: the load must be as prepared, the levels within
        every ceiling and as this driver last set them."""
        check_load, check_levels = self.expected_load_ohm is not None, self.max_vpp is not None
        if check_levels:
            self._ensure_vpp_unit()
        commands = (["OUTP:LOAD?"] if check_load else []) + (["VOLT?", "VOLT:OFFS?"] if check_levels else [])
        if not commands:
            return
        held = self._readbacks.peek("amplitude"), self._readbacks.peek("offset")
        values = self._conn.query_floats(commands)
        if check_load:
            self._check_prepared_load(values.pop(0))
        if check_levels:
            vpp, offset = values
            self._readbacks.store("amplitude", vpp)
            self._readbacks.store("offset", offset)
            self._check_ceiling(vpp, offset)
            self._check_unchanged(held, (vpp, offset))

    def _check_prepared_load(self, value: float) -> None:
        load = self._store_load(value)
        expected = self.expected_load_ohm
        assert expected is not None
        if not (math.isinf(load) if math.isinf(expected) else math.isclose(load, expected, **LOAD_TOLERANCE)):
            raise ReadbackMismatch(
                f"output load is {_load_text(load)} but the bench prepared {_load_text(expected)}",
                "run prepare_safe() again before switching the output on",
            )

    def _check_unchanged(self, held: tuple[object, object], fresh: tuple[float, float]) -> None:
        """The levels read before `OUTP ON` must be those this driver last set or read back."""
        for what, unit, before, now in zip(("amplitude", "offset"), ("Vpp", "V"), held, fresh):
            if isinstance(before, float) and not math.isclose(before, now, **LEVEL_TOLERANCE):
                self._readbacks.clear()
                raise ReadbackMismatch(
                    f"{what} reads {now:g} {unit} before OUTP ON but was set to {before:g} {unit}; the output was"
                    " not switched on",
                    "make sure nobody changes the generator at its front panel during a sweep, then run again",
                )

    def output_state(self) -> tuple[bool, float, float, float]:
        """(output on, frequency Hz, amplitude, load Ω) in one round trip (`OUTP?;:FREQ?;:VOLT?;:OUTP:LOAD?`)."""
        commands = ["OUTP?", "FREQ?", "VOLT?", "OUTP:LOAD?"]
        on, *numbers = self._conn.query_many(commands)
        freq, vpp, load = (reply_float(reply, command, self._conn) for reply, command in zip(numbers, commands[1:]))
        output = reply_bool(on, commands[0], self._conn)
        self._readbacks.store("output", output)
        return output, freq, vpp, self._store_load(load)

    # ----- checks and cache ------------------------------------------------------------------------

    def _set(self, key: str, command: str, *also: str) -> None:
        """Send a checked setting after dropping the read-backs it can change; on failure drop them all."""
        self._readbacks.forget(key, *also)
        try:
            self._conn.write(command)
        except BaseException:
            self._readbacks.clear()  # the unit may or may not have taken it
            raise

    def _query(self, command: str) -> str:
        return self._conn.query(command)

    def _ensure_vpp_unit(self) -> None:
        if self._readbacks.text("unit", self.amplitude_unit) != "VPP":
            self.set_amplitude_unit("VPP")

    @staticmethod
    def _function_name(name: str) -> str:
        word = name.strip().upper()
        for short, (long, _) in FUNCTIONS.items():
            if word in (short, long):
                return short
        raise LimitExceeded(f"function {name!r} is not one the 33220A has",
                            "use one of SIN, SQU, RAMP, PULS, NOIS, DC, USER")

    @staticmethod
    def _check_range(what: str, value: float, low: float, high: float, unit: str, context: str) -> None:
        if not (math.isfinite(value) and low <= value <= high):
            raise LimitExceeded(
                f"{what} {value:g} {unit} is outside {low:g}–{high:g} {unit} {context}",
                f"choose a {what} within that range; nothing was sent",
            )

    @staticmethod
    def _check_load(ohms: float) -> None:
        low, high = LOAD_RANGE_OHM
        if not (math.isinf(ohms) and ohms > 0) and not (low <= ohms <= high):
            raise LimitExceeded(
                f"output load {ohms:g} Ω is outside {low:g}–{high:g} Ω",
                "give the amplifier's input resistance in that range, or math.inf for a high-Z input; "
                "nothing was sent",
            )

    @staticmethod
    def _check_amplitude(vpp: float, offset_v: float, load_ohm: float) -> None:
        low, high = amplitude_range_vpp(load_ohm)
        where = f"into OUTP:LOAD {_load_text(load_ohm)}"
        Agilent33220A._check_range("amplitude", vpp, low, high, "Vpp", where)
        vmax = max_level_v(load_ohm)
        if abs(offset_v) + vpp / 2 > vmax * (1 + 1e-12):
            raise LimitExceeded(
                f"|offset| + Vpp/2 = {abs(offset_v) + vpp / 2:g} V exceeds {vmax:g} V {where}",
                "lower the amplitude or the offset; nothing was sent",
            )

    def _check_ceiling(self, vpp: float, offset_v: float) -> None:
        _check_ceiling(vpp, offset_v, self.max_vpp)

    def _check_readback(self, what: str, wanted: float, actual: float, unit: str,
                        tolerance: dict[str, float]) -> None:
        if not math.isclose(actual, wanted, **tolerance):
            self._readbacks.clear()
            raise ReadbackMismatch(
                f"{what} read back as {actual:g} {unit} after setting {wanted:g} {unit}",
                "the instrument adjusted the value; check its limits for the present settings",
            )
