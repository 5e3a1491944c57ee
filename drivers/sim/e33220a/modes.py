"""Burst, sweep and modulation modes: which one is on, their settings, and the coupling between them.

Only one mode is active at a time: enabling AM, FM, PM, FSK, PWM, sweep or burst turns the others off.
Modulation and sweep need a carrier that supports them (not pulse, noise or DC; PWM needs pulse).
"""

from __future__ import annotations

import math

from labrig.drivers.sim.e33220a import source
from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import (
    ANGLE,
    FREQUENCY,
    PERCENT,
    PLAIN,
    TIME,
    CommandError,
    boolean,
    limit_word,
    nr3,
    number,
)
from labrig.drivers.sim.e33220a.spec import (
    Bound,
    Handlers,
    Node,
    choice,
    flag,
    limit_query,
    no_params,
    numeric,
    numeric_value,
    single,
)

INTERNAL_SHAPES = ("SINusoid", "SQUare", "RAMP", "NRAMp", "TRIangle", "NOISe", "USER")
SOURCES = ("INTernal", "EXTernal")
CARRIERS = source.CARRIERS
MAX_BURST_CYCLES = 50_000
BURST_PERIOD_RANGE_S = (1e-6, 500.0)


def mode_switch(mode: str):
    """`set`/`get` handlers of AM:STAT, SWE:STAT, BURS:STAT, …: ON selects `mode`, OFF returns to CONT."""
    def set_state(inst: Core, params: list[str]) -> None:
        on = boolean(single(params))
        state = inst.state
        if not on:
            if state.source.mode == mode:
                state.source.mode = "CONT"
            return
        if state.source.function not in CARRIERS[mode]:
            raise CommandError(-221)
        if mode == "BURST" and state.source.function == "NOIS" and state.burst.mode != "GAT":
            raise CommandError(-221)  # noise bursts only in gated mode
        state.source.mode = mode
        if mode == "BURST":
            fit_burst_period(inst)

    def get_state(inst: Core, params: list[str]) -> str:
        no_params(params)
        return "1" if inst.state.source.mode == mode else "0"
    return {"set": set_state, "get": get_state}


def _modulation(keyword: str, group: str, spec: tuple[str, dict[str, float], Bound, Bound, float],
                rate_range: tuple[float, float], rate_default: float, rate_keyword: str = "FREQuency",
                extra: tuple[Node, ...] = (), amount: Handlers | None = None) -> Node:
    """The node of one modulation subsystem (its amount, internal shape/rate, source and state)."""
    amount_keyword, units, low, high, default = spec
    handlers = amount or numeric(f"{group}.amount", units, low, high, default)
    return Node(keyword, children=(
        Node(amount_keyword, **handlers, children=extra),
        Node("INTernal", children=(
            Node("FUNCtion", **choice(f"{group}.shape", INTERNAL_SHAPES)),
            Node(rate_keyword, **numeric(f"{group}.internal_hz", FREQUENCY, *rate_range, rate_default)),
        )),
        Node("SOURce", **choice(f"{group}.source", SOURCES)),
        Node("STATe", **mode_switch(group.upper())),
    ))


def fm_deviation_high(inst: Core) -> float:
    """Deviation ≤ carrier and carrier + deviation ≤ the function's upper limit + 100 kHz."""
    carrier = inst.state.source.frequency_hz
    return max(1e-6, min(carrier, source.frequency_limits(inst)[1] + 100e3 - carrier))


def pwm_width_high(inst: Core) -> float:
    return max(0.0, min(inst.state.source.pulse_width_s, 1 / inst.state.source.frequency_hz
                        - inst.state.source.pulse_width_s))


# ----- sweep ---------------------------------------------------------------------------------------

def _sweep_limits(inst: Core) -> tuple[float, float]:
    return source.frequency_limits(inst)


def _center_span(inst: Core, center: float | None = None, span: float | None = None) -> None:
    """Set start/stop from a new center or span; one -222 if the result had to be clipped."""
    sweep = inst.state.sweep
    center = (sweep.start_hz + sweep.stop_hz) / 2 if center is None else center
    span = sweep.stop_hz - sweep.start_hz if span is None else span
    low, high = _sweep_limits(inst)
    start, stop = center - span / 2, center + span / 2
    if not (low <= start <= high and low <= stop <= high):
        inst.queue_error(-222)
    sweep.start_hz, sweep.stop_hz = min(max(start, low), high), min(max(stop, low), high)


def _raw_frequency(inst: Core, text: str, low: float, high: float, default: float) -> float:
    word = limit_word(text)
    return {"MIN": low, "MAX": high, "DEF": default}[word] if word else number(text, FREQUENCY)


def set_center(inst: Core, params: list[str]) -> None:
    low, high = _sweep_limits(inst)
    _center_span(inst, center=_raw_frequency(inst, single(params), low, high, 550.0))


def get_center(inst: Core, params: list[str]) -> str:
    asked = limit_query(params, *_sweep_limits(inst))
    sweep = inst.state.sweep
    return nr3((sweep.start_hz + sweep.stop_hz) / 2 if asked is None else asked)


def set_span(inst: Core, params: list[str]) -> None:
    low, high = _sweep_limits(inst)
    _center_span(inst, span=_raw_frequency(inst, single(params), -(high - low), high - low, 900.0))


def get_span(inst: Core, params: list[str]) -> str:
    low, high = _sweep_limits(inst)
    asked = limit_query(params, -(high - low), high - low)
    sweep = inst.state.sweep
    return nr3(sweep.stop_hz - sweep.start_hz if asked is None else asked)


def _marker_limits(inst: Core) -> tuple[float, float]:
    sweep = inst.state.sweep
    return min(sweep.start_hz, sweep.stop_hz), max(sweep.start_hz, sweep.stop_hz)


SWEEP_FREQUENCIES = (
    Node("STARt", **numeric("sweep.start_hz", FREQUENCY, lambda i: _sweep_limits(i)[0],
                            lambda i: _sweep_limits(i)[1], 100.0)),
    Node("STOP", **numeric("sweep.stop_hz", FREQUENCY, lambda i: _sweep_limits(i)[0],
                           lambda i: _sweep_limits(i)[1], 1e3)),
    Node("CENTer", set=set_center, get=get_center),
    Node("SPAN", set=set_span, get=get_span),
)
SWEEP = Node("SWEep", children=(
    Node("SPACing", **choice("sweep.spacing", ("LINear", "LOGarithmic"))),
    Node("TIME", **numeric("sweep.time_s", TIME, 1e-3, 500.0, 1.0)),
    Node("STATe", **mode_switch("SWEEP")),
))
MARKER = Node("MARKer", **flag("sweep.marker"), children=(
    Node("FREQuency", **numeric("sweep.marker_hz", FREQUENCY, lambda i: _marker_limits(i)[0],
                                lambda i: _marker_limits(i)[1], 500.0)),
))


# ----- burst ---------------------------------------------------------------------------------------

def min_burst_period(inst: Core) -> float:
    """Burst period > cycles / frequency + 200 ns (User's Guide, BURS:INT:PER)."""
    burst = inst.state.burst
    cycles = 1.0 if math.isinf(burst.ncycles) else burst.ncycles
    return max(BURST_PERIOD_RANGE_S[0], cycles / inst.state.source.frequency_hz + 200e-9)


def fit_burst_period(inst: Core) -> None:
    burst = inst.state.burst
    low = min_burst_period(inst)
    if burst.period_s < low and inst.state.trigger.source == "IMM":
        burst.period_s = min(low, BURST_PERIOD_RANGE_S[1])
        inst.queue_error(-221)


def check_infinite(inst: Core) -> None:
    burst = inst.state.burst
    if math.isinf(burst.ncycles) and inst.state.trigger.source == "IMM" and burst.mode == "TRIG":
        burst.ncycles = float(MAX_BURST_CYCLES)
        inst.queue_error(-221)  # an endless burst needs a BUS or EXT trigger
    fit_burst_period(inst)


def angle(path_group: str, field_name: str, low_deg: float, high_deg: float,
          default_deg: float) -> Handlers:
    """`set`/`get` handlers for an angle stored in degrees and exchanged in the UNIT:ANGL unit."""
    def scale(inst: Core) -> float:
        return math.pi / 180 if inst.state.system.angle_unit == "RAD" else 1.0

    def set_angle(inst: Core, params: list[str]) -> None:
        k = scale(inst)
        value = numeric_value(inst, single(params), ANGLE, low_deg * k, high_deg * k, default_deg * k)
        setattr(getattr(inst.state, path_group), field_name, value / k)

    def get_angle(inst: Core, params: list[str]) -> str:
        k = scale(inst)
        asked = limit_query(params, low_deg * k, high_deg * k)
        return nr3(getattr(getattr(inst.state, path_group), field_name) * k if asked is None else asked)
    return {"set": set_angle, "get": get_angle}


BURST = Node("BURSt", children=(
    Node("MODE", **choice("burst.mode", ("TRIGgered", "GATed"))),
    Node("NCYCles", **numeric("burst.ncycles", PLAIN, 1.0, float(MAX_BURST_CYCLES), 1.0, integer=True,
                              allow_inf=True, after=check_infinite)),
    Node("INTernal", children=(
        Node("PERiod", **numeric("burst.period_s", TIME, min_burst_period, BURST_PERIOD_RANGE_S[1], 10e-3)),
    )),
    Node("PHASe", **angle("burst", "phase", -360.0, 360.0, 0.0)),
    Node("STATe", **mode_switch("BURST")),
    Node("GATE", children=(Node("POLarity", **choice("burst.gate_polarity", ("NORMal", "INVerted"))),)),
))


AM = _modulation("AM", "am", ("DEPTh", PERCENT, 0.0, 120.0, 100.0), (2e-3, 20e3), 100.0)
FM = _modulation("FM", "fm", ("DEViation", FREQUENCY, 1e-6, fm_deviation_high, 100.0), (2e-3, 20e3), 10.0)
PM = _modulation("PM", "pm", ("DEViation", ANGLE, 0.0, 360.0, 180.0), (2e-3, 20e3), 10.0,
                 amount=angle("pm", "amount", 0.0, 360.0, 180.0))
FSK = _modulation("FSKey", "fsk", ("FREQuency", FREQUENCY, 1e-6, lambda i: source.frequency_limits(i)[1], 100.0),
                  (2e-3, 100e3), 10.0, rate_keyword="RATE")
PWM = _modulation("PWM", "pwm", ("DEViation", TIME, 0.0, pwm_width_high, 10e-6), (2e-3, 20e3), 10.0,
                  extra=(Node("DCYCle", **numeric("pwm.amount2", PERCENT, 0.0, 50.0, 1.0)),))
