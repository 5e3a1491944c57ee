"""A SCPI emulator of the Agilent 33220A generator, faithful to the manual for the commands labrig uses.

It models what makes the real unit dangerous to drive carelessly: out-of-range values are clipped AND
`-222` is queued, `OUTP:LOAD` only changes the displayed levels (the physical output stays put), and the
50 Ω source impedance doubles the voltage into a high-impedance input.  Serve it with `SCPIServer`.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass
from typing import Callable

SOURCE_IMPEDANCE_OHM = 50.0
MIN_EMF_VPP = 0.02   # 10 mVpp into 50 Ω
MAX_EMF_VPP = 20.0   # 10 Vpp into 50 Ω, 20 Vpp open circuit
MAX_EMF_PEAK_V = 10.0  # |offset| + Vpp/2, open circuit
DEFAULT_EMF_VPP = 0.2  # 100 mVpp into 50 Ω
LOAD_RANGE_OHM = (1.0, 10_000.0)
ERROR_QUEUE_DEPTH = 20
INF_REPLY = "9.9E+37"

#: Function keyword (long form, uppercase part = short form) -> frequency range in Hz.
FUNCTIONS: dict[str, tuple[float, float]] = {
    "SINusoid": (1e-6, 20e6),
    "SQUare": (1e-6, 20e6),
    "RAMP": (1e-6, 200e3),
    "PULSe": (500e-6, 5e6),
    "NOISe": (1e-6, 20e6),
    "DC": (1e-6, 20e6),
    "USER": (1e-6, 6e6),
}
#: Vpp / Vrms per function for VOLT:UNIT VRMS and DBM (noise, DC and arbitrary treated as sine).
CREST_FACTOR = {"SIN": 2 * math.sqrt(2), "SQU": 2.0, "RAMP": 2 * math.sqrt(3), "PULS": 2.0}

ERROR_TEXT = {
    -102: "Syntax error",
    -104: "Data type error",
    -108: "Parameter not allowed",
    -109: "Missing parameter",
    -113: "Undefined header",
    -131: "Invalid suffix",
    -221: "Settings conflict",
    -222: "Data out of range",
    -224: "Illegal parameter value",
    -350: "Queue overflow",
}

FREQUENCY_UNITS = {"": 1.0, "HZ": 1.0, "KHZ": 1e3, "MHZ": 1e6}  # SCPI: MHZ is megahertz
VOLT_UNITS = {"": 1.0, "V": 1.0, "MV": 1e-3, "VPP": 1.0, "MVPP": 1e-3}
OFFSET_UNITS = {"": 1.0, "V": 1.0, "MV": 1e-3}
LOAD_UNITS = {"": 1.0, "OHM": 1.0, "KOHM": 1e3}

_NUMBER = re.compile(r"([+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)[ \t]*([A-Za-z]*)")
_MNEMONIC = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


class _CommandError(Exception):
    """Aborts the rest of the message: the command could not be parsed or executed at all."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def keyword_matches(token: str, keyword: str) -> bool:
    """SCPI keyword rule: exactly the short form (uppercase part) or the long form, any case."""
    return token.isascii() and token.upper() in (short_form(keyword), keyword.upper())


def _upper(text: str) -> str:
    """ASCII-only upper case, so that e.g. a dotless ı never turns into a keyword letter."""
    return text.upper() if text.isascii() else text


def short_form(keyword: str) -> str:
    """The short form of a mnemonic such as `SINusoid` -> `SIN`."""
    return "".join(ch for ch in keyword if not ch.islower())


def nr3(value: float) -> str:
    """Format as the 33220A's NR3 reply, e.g. `+1.000000000000000E+04`."""
    return f"{value:+.15E}"


@dataclass(frozen=True)
class _Node:
    """One node of the SCPI header tree; `setter`/`getter` name handler methods on the emulator."""

    keyword: str
    children: tuple["_Node", ...] = ()
    optional: bool = False
    setter: str | None = None
    getter: str | None = None


_TREE = _Node("", children=(
    _Node("SOURce", optional=True, children=(
        _Node("FUNCtion", setter="_set_function", getter="_get_function"),
        _Node("FREQuency", setter="_set_frequency", getter="_get_frequency"),
        _Node("VOLTage", setter="_set_amplitude", getter="_get_amplitude", children=(
            _Node("UNIT", setter="_set_unit", getter="_get_unit"),
            _Node("OFFSet", setter="_set_offset", getter="_get_offset"),
        )),
    )),
    _Node("APPLy", getter="_get_apply", children=(
        _Node("SINusoid", setter="_apply_sine"),
    )),
    _Node("OUTPut", setter="_set_output", getter="_get_output", children=(
        _Node("LOAD", setter="_set_load", getter="_get_load"),
    )),
    _Node("SYSTem", children=(
        _Node("ERRor", getter="_get_error", children=(_Node("NEXT", getter="_get_error"),)),
        _Node("VERSion", getter="_get_version"),
        _Node("COMMunicate", children=(
            _Node("RLSTate", setter="_set_rlstate", getter="_get_rlstate"),
        )),
    )),
))

_COMMON = {  # common command -> (setter, getter)
    "*IDN": (None, "_get_idn"),
    "*RST": ("_reset", None),
    "*CLS": ("_clear_status", None),
    "*OPC": ("_noop", "_get_opc"),
    "*WAI": ("_noop", None),
}


def _resolve(node: _Node, tokens: list[str]) -> list[tuple[_Node, bool]] | None:
    """Path of (node, typed) matching `tokens` below `node`, skipping optional nodes; None if none."""
    if not tokens:
        return []
    for child in node.children:
        if keyword_matches(tokens[0], child.keyword):
            rest = _resolve(child, tokens[1:])
            if rest is not None:
                return [(child, True), *rest]
        if child.optional:
            rest = _resolve(child, tokens)
            if rest:
                return [(child, False), *rest]
    return None


@dataclass(frozen=True)
class EmulatorSnapshot:
    """The generator's state at one instant; terminal values are what the attached load really sees."""

    output_on: bool
    function: str
    frequency_hz: float
    amplitude_vpp: float      # displayed, i.e. scaled to the OUTP:LOAD setting
    amplitude_unit: str
    offset_v: float           # displayed
    load_ohm: float           # the OUTP:LOAD setting (math.inf for INF)
    attached_load_ohm: float  # what is really connected
    terminal_vpp: float       # real peak-to-peak volts across the attached load; 0 while output is off
    terminal_offset_v: float  # real DC volts across the attached load; 0 while output is off
    remote_state: str
    changed_at: float


class Emulator33220A:
    """SCPI state machine of a 33220A: `handle(line)` executes one message and returns its reply or None."""

    model = "33220A"

    def __init__(
        self,
        serial: str = "MY44012345",
        firmware: str = "2.02-2.02-22-2",
        attached_load_ohm: float = math.inf,
        clock: Callable[[], float] = time.monotonic,
        command_delay_s: float = 1e-3,
        reset_delay_s: float = 50e-3,
        manufacturer: str = "Agilent Technologies",
    ) -> None:
        self.serial = serial
        self.firmware = firmware
        self.manufacturer = manufacturer
        self.command_delay_s = command_delay_s
        self.reset_delay_s = reset_delay_s
        self._clock = clock
        self._lock = threading.RLock()
        self._attached_load_ohm = attached_load_ohm
        self._errors: list[tuple[int, str]] = []
        self._remote_state = "LOC"
        self.output_log: list[tuple[float, bool]] = []
        self._output_on = False
        self._apply_defaults()
        self._changed_at = clock()

    # ----- public, thread-safe -------------------------------------------------------------------

    def handle(self, line: str) -> str | None:
        """Execute one message (commands joined by `;`) and return the joined query replies, or None."""
        with self._lock:
            before = self._state_key()
            replies = self._execute_message(line)
            if self._state_key() != before:
                self._changed_at = max(self._changed_at, self._clock())
        return ";".join(replies) if replies else None

    def snapshot(self) -> EmulatorSnapshot:
        """A consistent copy of the physical state, safe to take from any thread."""
        with self._lock:
            return self._snapshot()

    @property
    def attached_load_ohm(self) -> float:
        """Resistance really connected to the output (math.inf for an open or high-Z input)."""
        return self._attached_load_ohm

    @attached_load_ohm.setter
    def attached_load_ohm(self, ohms: float) -> None:
        with self._lock:
            self._attached_load_ohm = ohms
            self._changed_at = max(self._changed_at, self._clock())

    def error_queue(self) -> list[tuple[int, str]]:
        """A copy of the pending errors, oldest first (the unit's queue, without reading it)."""
        with self._lock:
            return list(self._errors)

    # ----- state helpers -------------------------------------------------------------------------

    def _apply_defaults(self) -> None:
        """Factory state restored by *RST: sine, 1 kHz, 100 mVpp into 50 Ω, 0 V, output off, load 50 Ω."""
        self._set_output_state(False)
        self._function = "SIN"
        self._frequency_hz = 1e3
        self._load_ohm = 50.0
        self._unit = "VPP"
        self._emf_vpp = DEFAULT_EMF_VPP
        self._emf_offset_v = 0.0

    def _display_factor(self) -> float:
        """Displayed level / open-circuit level for the present load setting (1 for INF)."""
        load = self._load_ohm
        return 1.0 if math.isinf(load) else load / (load + SOURCE_IMPEDANCE_OHM)

    def _set_output_state(self, on: bool) -> None:
        if self._output_on is not on:
            self._output_on = on
            self.output_log.append((self._clock(), on))

    def _queue_error(self, code: int) -> None:
        if len(self._errors) >= ERROR_QUEUE_DEPTH:
            self._errors[-1] = (-350, ERROR_TEXT[-350])
        else:
            self._errors.append((code, ERROR_TEXT[code]))

    def _state_key(self) -> tuple:
        snap = self._snapshot(changed_at=0.0)
        return tuple(value for name, value in vars(snap).items() if name != "changed_at")

    def _snapshot(self, changed_at: float | None = None) -> EmulatorSnapshot:
        factor = self._display_factor()
        attached = self._attached_load_ohm
        divider = 1.0 if math.isinf(attached) else attached / (attached + SOURCE_IMPEDANCE_OHM)
        on = self._output_on
        return EmulatorSnapshot(
            output_on=on,
            function=self._function,
            frequency_hz=self._frequency_hz,
            amplitude_vpp=self._emf_vpp * factor,
            amplitude_unit=self._unit,
            offset_v=self._emf_offset_v * factor,
            load_ohm=self._load_ohm,
            attached_load_ohm=attached,
            terminal_vpp=self._emf_vpp * divider if on else 0.0,
            terminal_offset_v=self._emf_offset_v * divider if on else 0.0,
            remote_state=self._remote_state,
            changed_at=self._changed_at if changed_at is None else changed_at,
        )

    # ----- parsing -------------------------------------------------------------------------------

    def _execute_message(self, line: str) -> list[str]:
        replies: list[str] = []
        current = _TREE
        current_typed = False
        for raw in _split_commands(line.strip("\r\n")):
            command = raw.strip()
            if not command:
                continue
            try:
                if command.startswith("*"):
                    reply = self._execute_common(command)
                else:
                    reply, current, current_typed = self._execute_tree(command, current, current_typed)
            except _CommandError as exc:
                self._queue_error(exc.code)
                break  # a command error discards the rest of the message
            if reply is not None:
                replies.append(reply)
        return replies

    def _execute_common(self, command: str) -> str | None:
        header, params = _split_header(command)
        query = header.endswith("?")
        entry = _COMMON.get(_upper(header[:-1] if query else header))
        handler = None if entry is None else entry[1 if query else 0]
        if handler is None:
            raise _CommandError(-113)
        if params:
            raise _CommandError(-108)
        self._pause(self.reset_delay_s if handler == "_reset" else self.command_delay_s)
        return getattr(self, handler)([]) if query else getattr(self, handler)()

    def _execute_tree(self, command: str, current: _Node, current_typed: bool) -> tuple[str | None, _Node, bool]:
        header, params = _split_header(command)
        query = header.endswith("?")
        path_text = header[:-1] if query else header
        absolute = path_text.startswith(":")
        tokens = path_text[1:].split(":") if absolute else path_text.split(":")
        if not all(_MNEMONIC.fullmatch(token) for token in tokens):
            raise _CommandError(-113 if all(tokens) else -102)
        start = _TREE if absolute else current
        path = _resolve(start, tokens)
        if path is None and start is not _TREE and not current_typed:
            start, path = _TREE, _resolve(_TREE, tokens)  # the present path was only implied: use the root
        if path is None:
            raise _CommandError(-113)
        leaf = path[-1][0]
        handler = leaf.getter if query else leaf.setter
        if handler is None:
            raise _CommandError(-113)
        self._pause(self.command_delay_s)
        if query:
            reply = getattr(self, handler)(params)
        else:
            getattr(self, handler)(params)
            reply = None
        parents = [start] + [node for node, _ in path[:-1]]
        typed_parent = (start is not _TREE and current_typed) or any(typed for _, typed in path[:-1])
        return reply, parents[-1], typed_parent

    def _pause(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    # ----- parameter helpers ---------------------------------------------------------------------

    @staticmethod
    def _single(params: list[str], required: bool = True) -> str | None:
        if len(params) > 1:
            raise _CommandError(-108)
        if not params:
            if required:
                raise _CommandError(-109)
            return None
        return params[0]

    @staticmethod
    def _number(text: str, units: dict[str, float], low: float, high: float, default: float) -> float:
        """A numeric parameter: a number with an allowed suffix, or MIN/MAX/DEF."""
        word = _upper(text)
        if word in ("MIN", "MINIMUM"):
            return low
        if word in ("MAX", "MAXIMUM"):
            return high
        if word in ("DEF", "DEFAULT"):
            return default
        match = _NUMBER.fullmatch(text)
        if match is None:
            raise _CommandError(-224 if _MNEMONIC.fullmatch(text) else -104)
        number, suffix = match.groups()
        if suffix.upper() not in units:
            raise _CommandError(-131)
        return float(number) * units[suffix.upper()]

    def _parse_only(self, params: list[str], units: list[dict[str, float]]) -> None:
        """Raise the command error a parameter list would cause, without changing any state."""
        for text, allowed in zip(params, units):
            self._number(text, allowed, 0.0, 0.0, 0.0)

    def _clip(self, value: float, low: float, high: float) -> float:
        """Clip to [low, high] and queue -222 if clipping was needed, as the real unit does remotely."""
        if value < low or value > high:
            self._queue_error(-222)
            return min(max(value, low), high)
        return value

    @staticmethod
    def _keyword(text: str, keywords: list[str]) -> str:
        for keyword in keywords:
            if keyword_matches(text, keyword):
                return short_form(keyword)
        raise _CommandError(-224)

    def _query_limit(self, params: list[str], low: float, high: float) -> float | None:
        """For `X? MIN|MAX` queries: the limit asked for, or None for a plain query."""
        word = self._single(params, required=False)
        if word is None:
            return None
        word = _upper(word)
        if word in ("MIN", "MINIMUM"):
            return low
        if word in ("MAX", "MAXIMUM"):
            return high
        raise _CommandError(-224)

    # ----- amplitude units -----------------------------------------------------------------------

    def _vpp_from_unit(self, value: float) -> float:
        crest = CREST_FACTOR.get(self._function, CREST_FACTOR["SIN"])
        if self._unit == "VRMS":
            return value * crest
        if self._unit == "DBM":
            vrms = math.sqrt(1e-3 * self._load_ohm * 10 ** (min(value, 300.0) / 10))
            return vrms * crest
        return value

    def _unit_from_vpp(self, vpp: float) -> float:
        crest = CREST_FACTOR.get(self._function, CREST_FACTOR["SIN"])
        if self._unit == "VRMS":
            return vpp / crest
        if self._unit == "DBM":
            vrms = vpp / crest
            return 10 * math.log10(vrms * vrms / self._load_ohm / 1e-3)
        return vpp

    def _amplitude_limits_vpp(self) -> tuple[float, float]:
        """Displayed Vpp range allowed with the present offset and load."""
        factor = self._display_factor()
        high_emf = MAX_EMF_VPP - 2 * abs(self._emf_offset_v)
        return MIN_EMF_VPP * factor, max(high_emf, MIN_EMF_VPP) * factor

    def _offset_limit_v(self) -> float:
        return (MAX_EMF_PEAK_V - self._emf_vpp / 2) * self._display_factor()

    # ----- handlers: source ----------------------------------------------------------------------

    def _set_function(self, params: list[str]) -> None:
        function = self._keyword(self._single(params), list(FUNCTIONS))
        self._function = function
        low, high = self._frequency_limits()
        if not low <= self._frequency_hz <= high:
            self._frequency_hz = min(max(self._frequency_hz, low), high)
            self._queue_error(-221)

    def _get_function(self, params: list[str]) -> str:
        self._no_params(params)
        return self._function

    def _frequency_limits(self) -> tuple[float, float]:
        for keyword, limits in FUNCTIONS.items():
            if short_form(keyword) == self._function:
                return limits
        return FUNCTIONS["SINusoid"]

    def _set_frequency(self, params: list[str]) -> None:
        low, high = self._frequency_limits()
        value = self._number(self._single(params), FREQUENCY_UNITS, low, high, default=1e3)
        self._frequency_hz = round(self._clip(value, low, high), 6)  # 1 µHz resolution

    def _get_frequency(self, params: list[str]) -> str:
        low, high = self._frequency_limits()
        limit = self._query_limit(params, low, high)
        return nr3(self._frequency_hz if limit is None else limit)

    def _set_amplitude(self, params: list[str]) -> None:
        low_vpp, high_vpp = self._amplitude_limits_vpp()
        low, high = sorted((self._unit_from_vpp(low_vpp), self._unit_from_vpp(high_vpp)))
        default = self._unit_from_vpp(DEFAULT_EMF_VPP * self._display_factor())
        value = self._number(self._single(params), VOLT_UNITS, low, high, default=default)
        vpp = self._vpp_from_unit(value) if math.isfinite(value) else value
        self._emf_vpp = self._clip(vpp, low_vpp, high_vpp) / self._display_factor()

    def _get_amplitude(self, params: list[str]) -> str:
        low_vpp, high_vpp = self._amplitude_limits_vpp()
        limit = self._query_limit(params, low_vpp, high_vpp)
        vpp = self._emf_vpp * self._display_factor() if limit is None else limit
        return nr3(self._unit_from_vpp(vpp))

    def _set_unit(self, params: list[str]) -> None:
        unit = self._keyword(self._single(params), ["VPP", "VRMS", "DBM"])
        if unit == "DBM" and math.isinf(self._load_ohm):
            self._queue_error(-221)  # dBm needs a finite load
            return
        self._unit = unit

    def _get_unit(self, params: list[str]) -> str:
        self._no_params(params)
        return self._unit

    def _set_offset(self, params: list[str]) -> None:
        limit = self._offset_limit_v()
        value = self._number(self._single(params), OFFSET_UNITS, -limit, limit, default=0.0)
        self._emf_offset_v = self._clip(value, -limit, limit) / self._display_factor()

    def _get_offset(self, params: list[str]) -> str:
        limit = self._offset_limit_v()
        asked = self._query_limit(params, -limit, limit)
        return nr3(self._emf_offset_v * self._display_factor() if asked is None else asked)

    def _apply_sine(self, params: list[str]) -> None:
        """APPLy:SINusoid [freq[,amp[,offset]]]: omitted values keep their present setting; output goes ON."""
        if len(params) > 3:
            raise _CommandError(-108)
        if any(not p for p in params):
            raise _CommandError(-109)
        self._parse_only(params, [FREQUENCY_UNITS, VOLT_UNITS, OFFSET_UNITS])
        self._set_function(["SIN"])
        if params:
            self._set_frequency(params[:1])
        if len(params) >= 3:
            self._emf_offset_v = 0.0  # amplitude first with no offset, then the offset it allows
        if len(params) >= 2:
            self._set_amplitude(params[1:2])
        if len(params) >= 3:
            self._set_offset(params[2:3])
        self._set_output_state(True)

    def _get_apply(self, params: list[str]) -> str:
        self._no_params(params)
        factor = self._display_factor()
        amplitude = self._unit_from_vpp(self._emf_vpp * factor)
        offset = self._emf_offset_v * factor
        return f'"{self._function} {nr3(self._frequency_hz)},{nr3(amplitude)},{nr3(offset)}"'

    # ----- handlers: output ----------------------------------------------------------------------

    def _set_output(self, params: list[str]) -> None:
        word = _upper(self._single(params))
        if word in ("ON", "1"):
            self._set_output_state(True)
        elif word in ("OFF", "0"):
            self._set_output_state(False)
        else:
            raise _CommandError(-224)

    def _get_output(self, params: list[str]) -> str:
        self._no_params(params)
        return "1" if self._output_on else "0"

    def _set_load(self, params: list[str]) -> None:
        low, high = LOAD_RANGE_OHM
        text = self._single(params)
        if _upper(text) in ("INF", "INFINITY"):
            load = math.inf
        else:
            load = self._clip(self._number(text, LOAD_UNITS, low, high, default=50.0), low, high)
        self._load_ohm = load  # the open-circuit state is kept, so displayed levels rescale
        if math.isinf(load) and self._unit == "DBM":
            self._unit = "VPP"

    def _get_load(self, params: list[str]) -> str:
        low, high = LOAD_RANGE_OHM
        asked = self._query_limit(params, low, high)
        load = self._load_ohm if asked is None else asked
        return INF_REPLY if math.isinf(load) else nr3(load)

    # ----- handlers: system and common -----------------------------------------------------------

    def _get_error(self, params: list[str]) -> str:
        self._no_params(params)
        if not self._errors:
            return '+0,"No error"'
        code, text = self._errors.pop(0)
        return f'{code:+d},"{text}"'

    def _get_version(self, params: list[str]) -> str:
        self._no_params(params)
        return "1999.0"

    def _set_rlstate(self, params: list[str]) -> None:
        self._remote_state = self._keyword(self._single(params), ["LOCal", "REMote", "RWLock"])

    def _get_rlstate(self, params: list[str]) -> str:
        self._no_params(params)
        return self._remote_state

    def _get_idn(self, params: list[str]) -> str:
        return f"{self.manufacturer},{self.model},{self.serial},{self.firmware}"

    def _reset(self) -> None:
        self._apply_defaults()  # the error queue and the remote state survive *RST

    def _clear_status(self) -> None:
        self._errors.clear()

    def _get_opc(self, params: list[str]) -> str:
        return "1"

    def _noop(self) -> None:
        return None

    @staticmethod
    def _no_params(params: list[str]) -> None:
        if params:
            raise _CommandError(-108)


def _split_commands(line: str) -> list[str]:
    """Split a message on `;` outside double-quoted strings."""
    parts, current, quoted = [], [], False
    for ch in line:
        if ch == '"':
            quoted = not quoted
        if ch == ";" and not quoted:
            parts.append("".join(current))
            current = []
        else:
            current.append(ch)
    parts.append("".join(current))
    return parts


def _split_header(command: str) -> tuple[str, list[str]]:
    """`VOLT:OFFS 1.5` -> (`VOLT:OFFS`, [`1.5`]); parameters are comma-separated and stripped."""
    pieces = command.split(None, 1)
    if not pieces:
        raise _CommandError(-102)
    header = pieces[0]
    if len(pieces) == 1:
        return header, []
    return header, [param.strip() for param in pieces[1].split(",")]
