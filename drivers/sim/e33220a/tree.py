"""The 33220A's whole SCPI header tree, assembled from the subsystem modules."""

from __future__ import annotations

from labrig.drivers.sim.e33220a import modes, source
from labrig.drivers.sim.e33220a.apply import APPLY
from labrig.drivers.sim.e33220a.memory import DATA, FORMAT, MEMORY
from labrig.drivers.sim.e33220a.output import OUTPUT
from labrig.drivers.sim.e33220a.spec import Node, check_tree
from labrig.drivers.sim.e33220a.system import DISPLAY, STATUS, SYSTEM, UNIT
from labrig.drivers.sim.e33220a.trigger import TRIGGER

FREQUENCY = Node("FREQuency", **source.FREQUENCY_NODE_HANDLERS, children=modes.SWEEP_FREQUENCIES)

ROOT = Node("", children=(
    Node("SOURce", optional=True, children=(
        source.FUNCTION, FREQUENCY, source.VOLTAGE, source.PULSE,
        modes.AM, modes.FM, modes.PM, modes.FSK, modes.PWM, modes.SWEEP, modes.MARKER, modes.BURST,
    )),
    APPLY, OUTPUT, TRIGGER, SYSTEM, DISPLAY, UNIT, STATUS, MEMORY, DATA, FORMAT,
))

NODE_COUNT = check_tree(ROOT)
