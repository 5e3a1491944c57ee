"""SOURce subsystem: function, frequency, amplitude/offset/high/low with their coupling, waveform shapes."""

from __future__ import annotations

import math

from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import (
    FREQUENCY,
    LEVEL_SUFFIXES,
    PERCENT,
    TIME,
    VOLTS,
    CommandError,
    boolean,
    limit_word,
    nr3,
    round_digits,
    split_number,
    upper,
)
from labrig.drivers.sim.e33220a.spec import (
    Handlers,
    Node,
    choice,
    flag,
    keyword,
    limit_query,
    no_params,
    numeric,
    numeric_value,
    single,
)

MIN_EMF_VPP = 0.02     # 10 mVpp into 50 Ω
MAX_EMF_VPP = 20.0     # 10 Vpp into 50 Ω, 20 Vpp open circuit
MAX_EMF_PEAK_V = 10.0  # |offset| + Vpp/2, open circuit
LEVEL_DIGITS = 4       # amplitude and offset resolution: 4 digits
FREQUENCY_RESOLUTION_HZ = 1e-6

#: Function keyword (long form) -> frequency range in Hz.
FUNCTIONS: dict[str, tuple[float, float]] = {
    "SINusoid": (1e-6, 20e6), "SQUare": (1e-6, 20e6), "RAMP": (1e-6, 200e3), "PULSe": (500e-6, 5e6),
    "NOISe": (1e-6, 20e6), "DC": (1e-6, 20e6), "USER": (1e-6, 6e6),
}
FUNCTION_KEYWORDS = tuple(FUNCTIONS)
_SHORT_LIMITS = {"SIN": FUNCTIONS["SINusoid"], "SQU": FUNCTIONS["SQUare"], "RAMP": FUNCTIONS["RAMP"],
                 "PULS": FUNCTIONS["PULSe"], "NOIS": FUNCTIONS["NOISe"], "DC": FUNCTIONS["DC"],
                 "USER": FUNCTIONS["USER"]}
#: Vpp / Vrms per function (noise, DC and arbitrary treated as sine: see docs/instruments.md).
CREST_FACTOR = {"SIN": 2 * math.sqrt(2), "SQU": 2.0, "RAMP": 2 * math.sqrt(3), "PULS": 2.0}
#: Mode -> carrier functions it accepts (noise bursts only gated: see modes.mode_switch).
CARRIERS = {
    "AM": ("SIN", "SQU", "RAMP", "USER"), "FM": ("SIN", "SQU", "RAMP", "USER"),
    "PM": ("SIN", "SQU", "RAMP", "USER"), "FSK": ("SIN", "SQU", "RAMP", "USER"), "PWM": ("PULS",),
    "SWEEP": ("SIN", "SQU", "RAMP", "USER"), "BURST": ("SIN", "SQU", "RAMP", "PULS", "USER", "NOIS"),
}
MIN_PULSE_WIDTH_S = 20e-9
EDGE_RANGE_S = (5e-9, 100e-9)


# ----- coupled limits ----------------------------------------------------------------------------

def frequency_limits(inst: Core) -> tuple[float, float]:
    return _SHORT_LIMITS.get(inst.state.source.function, FUNCTIONS["SINusoid"])


def vmax(inst: Core) -> float:
    """Largest |level| at the output as displayed: 5 V into 50 Ω, 10 V into high-Z."""
    return MAX_EMF_PEAK_V * inst.display_factor()


def amplitude_limits_vpp(inst: Core) -> tuple[float, float]:
    """Displayed Vpp range allowed with the present offset and load."""
    factor = inst.display_factor()
    high_emf = MAX_EMF_VPP - 2 * abs(inst.state.source.emf_offset_v)
    return MIN_EMF_VPP * factor, max(high_emf, MIN_EMF_VPP) * factor


def offset_limit_v(inst: Core) -> float:
    """Largest |offset| displayed: Vmax − Vpp/2, or Vmax itself for FUNC DC (no amplitude applies)."""
    if inst.state.source.function == "DC":
        return vmax(inst)
    return (MAX_EMF_PEAK_V - inst.state.source.emf_vpp / 2) * inst.display_factor()


def vpp_from(inst: Core, value: float, unit: str) -> float:
    crest = CREST_FACTOR.get(inst.state.source.function, CREST_FACTOR["SIN"])
    if unit == "VRMS":
        return value * crest
    if unit == "DBM":
        load = inst.state.output.load_ohm
        return math.sqrt(1e-3 * load * 10 ** (min(value, 300.0) / 10)) * crest
    return value


def unit_from_vpp(inst: Core, vpp: float, unit: str | None = None) -> float:
    unit = unit or inst.state.source.unit
    crest = CREST_FACTOR.get(inst.state.source.function, CREST_FACTOR["SIN"])
    if unit == "VRMS":
        return vpp / crest
    if unit == "DBM":
        vrms = vpp / crest
        return 10 * math.log10(vrms * vrms / inst.state.output.load_ohm / 1e-3)
    return vpp


def displayed_vpp(inst: Core) -> float:
    return inst.state.source.emf_vpp * inst.display_factor()


# ----- function and frequency --------------------------------------------------------------------

def set_function(inst: Core, params: list[str]) -> None:
    source = inst.state.source
    function = keyword(single(params), FUNCTION_KEYWORDS)
    triggered_noise = function == "NOIS" and source.mode == "BURST" and inst.state.burst.mode != "GAT"
    if source.mode != "CONT" and (function not in CARRIERS[source.mode] or triggered_noise):
        source.mode = "CONT"  # the active modulation, sweep or burst is not available for this function
        inst.queue_error(-221)
    source.function = function
    low, high = frequency_limits(inst)
    if not low <= source.frequency_hz <= high:
        source.frequency_hz = min(max(source.frequency_hz, low), high)
        inst.queue_error(-221)
    if function == "DC":
        limit = MAX_EMF_PEAK_V
        source.emf_offset_v = min(max(source.emf_offset_v, -limit), limit)
    else:
        _fit_offset_to_amplitude(inst)
    _fit_pulse(inst)


def get_function(inst: Core, params: list[str]) -> str:
    no_params(params)
    return inst.state.source.function


def _fit_offset_to_amplitude(inst: Core) -> None:
    source = inst.state.source
    limit = MAX_EMF_PEAK_V - source.emf_vpp / 2
    if abs(source.emf_offset_v) > limit + 1e-12:
        source.emf_offset_v = math.copysign(limit, source.emf_offset_v)
        inst.queue_error(-221)


def store_frequency(inst: Core, hz: float) -> None:
    """Set the frequency (1 µHz resolution), keeping the pulse duty cycle if FUNC:PULS:HOLD DCYC."""
    source = inst.state.source
    old_period = 1.0 / source.frequency_hz
    source.frequency_hz = round(hz / FREQUENCY_RESOLUTION_HZ) * FREQUENCY_RESOLUTION_HZ or hz
    if source.function == "PULS" and source.pulse_hold == "DCYC":
        source.pulse_width_s = source.pulse_width_s / old_period / source.frequency_hz
    _fit_pulse(inst)
    _fit_square_duty(inst)


def set_frequency(inst: Core, params: list[str]) -> None:
    low, high = frequency_limits(inst)
    store_frequency(inst, numeric_value(inst, single(params), FREQUENCY, low, high, 1e3))


def get_frequency(inst: Core, params: list[str]) -> str:
    low, high = frequency_limits(inst)
    limit = limit_query(params, low, high)
    return nr3(inst.state.source.frequency_hz if limit is None else limit)


# ----- amplitude, offset, high and low -----------------------------------------------------------

def level_value(inst: Core, text: str, default_vpp: float) -> float:
    """An amplitude parameter in the present unit or with its own suffix (`1 VRMS`), as displayed Vpp."""
    low, high = amplitude_limits_vpp(inst)
    word = limit_word(text)
    if word is not None:
        return {"MIN": low, "MAX": high, "DEF": default_vpp * inst.display_factor()}[word]
    value, suffix = split_number(text)
    if suffix not in LEVEL_SUFFIXES:
        raise CommandError(-131)
    multiplier, unit = LEVEL_SUFFIXES[suffix]
    unit = unit or inst.state.source.unit
    if unit == "DBM" and math.isinf(inst.state.output.load_ohm):
        raise CommandError(-221)
    value = round_digits(value * multiplier, LEVEL_DIGITS)
    return inst.clip(vpp_from(inst, value, unit), low, high)


def set_amplitude(inst: Core, params: list[str]) -> None:
    vpp = level_value(inst, single(params), 0.2)
    inst.state.source.emf_vpp = vpp / inst.display_factor()


def get_amplitude(inst: Core, params: list[str]) -> str:
    low, high = amplitude_limits_vpp(inst)
    limit = limit_query(params, low, high)
    vpp = displayed_vpp(inst) if limit is None else limit
    return nr3(round_digits(unit_from_vpp(inst, vpp), 12))


def set_unit(inst: Core, params: list[str]) -> None:
    unit = keyword(single(params), ("VPP", "VRMS", "DBM"))
    if unit == "DBM" and math.isinf(inst.state.output.load_ohm):
        inst.queue_error(-221)  # dBm needs a finite load
        return
    inst.state.source.unit = unit


def set_offset(inst: Core, params: list[str]) -> None:
    limit = offset_limit_v(inst)
    value = numeric_value(inst, single(params), VOLTS, -limit, limit, 0.0)
    inst.state.source.emf_offset_v = round_digits(value, LEVEL_DIGITS, 1e-4) / inst.display_factor()


def get_offset(inst: Core, params: list[str]) -> str:
    limit = offset_limit_v(inst)
    asked = limit_query(params, -limit, limit)
    return nr3(inst.state.source.emf_offset_v * inst.display_factor() if asked is None else asked)


def _set_edge_level(inst: Core, params: list[str], high_side: bool) -> None:
    """VOLT:HIGH / VOLT:LOW: move one level, keep the other; amplitude and offset follow."""
    source, factor = inst.state.source, inst.display_factor()
    top = (source.emf_offset_v + source.emf_vpp / 2) * factor
    bottom = (source.emf_offset_v - source.emf_vpp / 2) * factor
    limit, min_vpp = vmax(inst), MIN_EMF_VPP * factor
    if high_side:
        value = numeric_value(inst, single(params), VOLTS, bottom + min_vpp, limit, 0.05 * factor * 2)
        top = round_digits(value, LEVEL_DIGITS, 1e-4)
    else:
        value = numeric_value(inst, single(params), VOLTS, -limit, top - min_vpp, -0.05 * factor * 2)
        bottom = round_digits(value, LEVEL_DIGITS, 1e-4)
    source.emf_vpp = (top - bottom) / factor
    source.emf_offset_v = (top + bottom) / 2 / factor


def set_high(inst: Core, params: list[str]) -> None:
    _set_edge_level(inst, params, high_side=True)


def set_low(inst: Core, params: list[str]) -> None:
    _set_edge_level(inst, params, high_side=False)


def get_high(inst: Core, params: list[str]) -> str:
    source = inst.state.source
    asked = limit_query(params, -vmax(inst), vmax(inst))
    return nr3((source.emf_offset_v + source.emf_vpp / 2) * inst.display_factor() if asked is None else asked)


def get_low(inst: Core, params: list[str]) -> str:
    source = inst.state.source
    asked = limit_query(params, -vmax(inst), vmax(inst))
    return nr3((source.emf_offset_v - source.emf_vpp / 2) * inst.display_factor() if asked is None else asked)


def set_range_auto(inst: Core, params: list[str]) -> None:
    """`ONCE` autoranges now and then turns autoranging off (the Guide), so `VOLT:RANG:AUTO?` reads 0."""
    word = single(params)
    inst.state.source.range_auto = False if upper(word) == "ONCE" else boolean(word)


def get_unit(inst: Core, params: list[str]) -> str:
    no_params(params)
    return inst.state.source.unit


# ----- square, ramp and pulse shapes -------------------------------------------------------------

def square_duty_limits(inst: Core) -> tuple[float, float]:
    """20–80 % up to 10 MHz, 40–60 % above (User's Guide, FUNC:SQU:DCYC)."""
    return (20.0, 80.0) if inst.state.source.frequency_hz <= 10e6 else (40.0, 60.0)


def _fit_square_duty(inst: Core) -> None:
    low, high = square_duty_limits(inst)
    source = inst.state.source
    if not low <= source.square_duty_pct <= high:
        source.square_duty_pct = min(max(source.square_duty_pct, low), high)
        if source.function == "SQU":
            inst.queue_error(-221)


def pulse_width_limits(inst: Core) -> tuple[float, float]:
    period = 1.0 / inst.state.source.frequency_hz
    return MIN_PULSE_WIDTH_S, max(MIN_PULSE_WIDTH_S, period - 1.6 * inst.state.source.pulse_edge_s)


def _fit_pulse(inst: Core) -> None:
    """Width ≤ period − 1.6 × edge and edge ≤ 0.625 × width: adjusted with -221 when violated.

    Only while the pulse function is selected: another function's frequency (a 15 MHz square) must not
    clip the stored pulse width, which the Guide says the unit remembers for when pulses are selected
    again; selecting PULS runs this check against the frequency then in force.
    """
    source = inst.state.source
    if source.function != "PULS":
        return
    low, high = pulse_width_limits(inst)
    if not low <= source.pulse_width_s <= high:
        source.pulse_width_s = min(max(source.pulse_width_s, low), high)
        inst.queue_error(-221)
    edge_high = max(EDGE_RANGE_S[0], min(EDGE_RANGE_S[1], 0.625 * source.pulse_width_s))
    if source.pulse_edge_s > edge_high:
        source.pulse_edge_s = edge_high


def set_pulse_period(inst: Core, params: list[str]) -> None:
    low_f, high_f = FUNCTIONS["PULSe"]
    period = numeric_value(inst, single(params), TIME, 1 / high_f, 1 / low_f, 1e-3)
    store_frequency(inst, 1.0 / period)


def get_pulse_period(inst: Core, params: list[str]) -> str:
    low_f, high_f = FUNCTIONS["PULSe"]
    asked = limit_query(params, 1 / high_f, 1 / low_f)
    return nr3(1.0 / inst.state.source.frequency_hz if asked is None else asked)


def set_pulse_width(inst: Core, params: list[str]) -> None:
    low, high = pulse_width_limits(inst)
    inst.state.source.pulse_width_s = numeric_value(inst, single(params), TIME, low, high, 100e-6)
    _fit_pulse(inst)


def get_pulse_width(inst: Core, params: list[str]) -> str:
    asked = limit_query(params, *pulse_width_limits(inst))
    return nr3(inst.state.source.pulse_width_s if asked is None else asked)


def set_pulse_duty(inst: Core, params: list[str]) -> None:
    period = 1.0 / inst.state.source.frequency_hz
    low, high = (limit / period * 100 for limit in pulse_width_limits(inst))
    duty = numeric_value(inst, single(params), PERCENT, low, high, 10.0)
    inst.state.source.pulse_width_s = duty / 100 * period
    _fit_pulse(inst)


def get_pulse_duty(inst: Core, params: list[str]) -> str:
    period = 1.0 / inst.state.source.frequency_hz
    low, high = (limit / period * 100 for limit in pulse_width_limits(inst))
    asked = limit_query(params, low, high)
    return nr3(inst.state.source.pulse_width_s / period * 100 if asked is None else asked)


def set_pulse_edge(inst: Core, params: list[str]) -> None:
    high = max(EDGE_RANGE_S[0], min(EDGE_RANGE_S[1], 0.625 * inst.state.source.pulse_width_s))
    inst.state.source.pulse_edge_s = numeric_value(inst, single(params), TIME, EDGE_RANGE_S[0], high, 5e-9)


def get_pulse_edge(inst: Core, params: list[str]) -> str:
    asked = limit_query(params, *EDGE_RANGE_S)
    return nr3(inst.state.source.pulse_edge_s if asked is None else asked)


def set_user(inst: Core, params: list[str]) -> None:
    name = single(params).upper()
    if inst.arb.points(name) is None:
        raise CommandError(785)
    inst.state.source.user_waveform = name


def get_user(inst: Core, params: list[str]) -> str:
    no_params(params)
    return inst.state.source.user_waveform


VOLTAGE = Node("VOLTage", set=set_amplitude, get=get_amplitude, children=(
    Node("UNIT", set=set_unit, get=get_unit),
    Node("OFFSet", set=set_offset, get=get_offset),
    Node("HIGH", set=set_high, get=get_high),
    Node("LOW", set=set_low, get=get_low),
    Node("RANGe", children=(
        Node("AUTO", set=set_range_auto, get=flag("source.range_auto")["get"]),
    )),
))

FUNCTION = Node("FUNCtion", set=set_function, get=get_function, children=(
    Node("SQUare", children=(
        Node("DCYCle", **numeric("source.square_duty_pct", PERCENT, lambda i: square_duty_limits(i)[0],
                                 lambda i: square_duty_limits(i)[1], 50.0)),
    )),
    Node("RAMP", children=(
        Node("SYMMetry", **numeric("source.ramp_symmetry_pct", PERCENT, 0.0, 100.0, 100.0)),
    )),
    Node("PULSe", children=(
        Node("WIDTh", set=set_pulse_width, get=get_pulse_width),
        Node("DCYCle", set=set_pulse_duty, get=get_pulse_duty),
        Node("TRANsition", set=set_pulse_edge, get=get_pulse_edge),
        Node("HOLD", **choice("source.pulse_hold", ("WIDTh", "DCYCle"))),
    )),
    Node("USER", set=set_user, get=get_user),
))

FREQUENCY_NODE_HANDLERS: Handlers = {"set": set_frequency, "get": get_frequency}
PULSE = Node("PULSe", children=(Node("PERiod", set=set_pulse_period, get=get_pulse_period),))
