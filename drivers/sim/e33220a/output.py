"""OUTPut subsystem: the output relay, OUTP:LOAD (display scaling only), polarity, Sync and trigger out."""

from __future__ import annotations

import math

from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import OHMS, boolean, nr3, upper
from labrig.drivers.sim.e33220a.spec import Node, choice, flag, limit_query, no_params, numeric_value, single

LOAD_RANGE_OHM = (1.0, 10_000.0)
INF_REPLY = "9.9E+37"


def set_output(inst: Core, params: list[str]) -> None:
    inst.set_output(boolean(single(params)))


def get_output(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "1" if inst.state.output.on else "0"


def set_load(inst: Core, params: list[str]) -> None:
    low, high = LOAD_RANGE_OHM
    text = single(params)
    if upper(text) in ("INF", "INFINITY"):
        load = math.inf
    else:
        load = numeric_value(inst, text, OHMS, low, high, 50.0)
    inst.state.output.load_ohm = load  # the open-circuit state is kept, so displayed levels rescale
    if math.isinf(load) and inst.state.source.unit == "DBM":
        inst.state.source.unit = "VPP"


def get_load(inst: Core, params: list[str]) -> str:
    asked = limit_query(params, *LOAD_RANGE_OHM)
    load = inst.state.output.load_ohm if asked is None else asked
    return INF_REPLY if math.isinf(load) else nr3(load)


OUTPUT = Node("OUTPut", set=set_output, get=get_output, children=(
    Node("LOAD", set=set_load, get=get_load),
    Node("POLarity", **choice("output.polarity", ("NORMal", "INVerted"))),
    Node("SYNC", **flag("output.sync")),
    Node("TRIGger", **flag("output.trigger_out"), children=(
        Node("SLOPe", **choice("output.trigger_out_slope", ("POSitive", "NEGative"))),
    )),
))
