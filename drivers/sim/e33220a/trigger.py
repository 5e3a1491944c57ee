"""TRIGger subsystem and the drive regime: what the output does given mode, trigger source and relay."""

from __future__ import annotations

import math

from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.modes import check_infinite
from labrig.drivers.sim.e33220a.parsing import TIME
from labrig.drivers.sim.e33220a.spec import Node, choice, no_params, numeric
from labrig.drivers.sim.e33220a.state import Settings
from labrig.drivers.sim.e33220a.timeline import CONTINUOUS, OFF, OTHER, Regime

MAX_TRIGGER_DELAY_S = 85.0


def drive_regime(state: Settings) -> Regime:
    """How the output carries the programmed sine now (see timeline.Regime)."""
    source = state.source
    if not state.output.on or source.function != "SIN":
        return OFF
    if source.mode == "CONT":
        return CONTINUOUS
    if source.mode != "BURST":
        return OTHER  # sweeps and modulation do not hold the programmed sine
    burst, cycle = state.burst, 1.0 / source.frequency_hz
    if burst.mode == "GAT":
        return Regime("gated", cycle_s=cycle, invert=burst.gate_polarity == "INV")
    length = math.inf if math.isinf(burst.ncycles) else burst.ncycles * cycle
    if state.trigger.source == "IMM":
        return Regime("periodic", period_s=burst.period_s, on_s=min(length, burst.period_s))
    return Regime("triggered", on_s=length, delay_s=state.trigger.delay_s)


def update_regime(inst: Core) -> None:
    inst.recorder.set_regime(inst.clock(), drive_regime(inst.state))


def fire(inst: Core, source: str) -> bool:
    """A trigger from `source` (BUS or EXT) at the present clock time; False if it started nothing."""
    update_regime(inst)
    return inst.recorder.trigger(inst.clock(), source)


def bus_trigger(inst: Core) -> None:
    """*TRG or TRIG: a software trigger; queues -211 unless the trigger source is BUS."""
    if inst.state.trigger.source != "BUS":
        inst.queue_error(-211)
        return
    fire(inst, "BUS")


def set_trigger_now(inst: Core, params: list[str]) -> None:
    no_params(params)
    bus_trigger(inst)


TRIGGER = Node("TRIGger", set=set_trigger_now, children=(
    Node("SOURce", **choice("trigger.source", ("IMMediate", "EXTernal", "BUS"), after=check_infinite)),
    Node("SLOPe", **choice("trigger.slope", ("POSitive", "NEGative"))),
    Node("DELay", **numeric("trigger.delay_s", TIME, 0.0, MAX_TRIGGER_DELAY_S, 0.0)),
    Node("IMMediate", set=set_trigger_now),
))
