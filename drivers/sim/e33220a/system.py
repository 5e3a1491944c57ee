"""SYSTem, DISPlay, UNIT and STATus subsystems."""

from __future__ import annotations

from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import string_param
from labrig.drivers.sim.e33220a.spec import Node, choice, event_register, flag, keyword, no_params, register, single

SCPI_VERSION = "1999.0"
MAX_DISPLAY_TEXT = 12


def get_error(inst: Core, params: list[str]) -> str:
    no_params(params)
    return inst.errors.pop()


def get_version(inst: Core, params: list[str]) -> str:
    no_params(params)
    return SCPI_VERSION


def beep(inst: Core, params: list[str]) -> None:
    no_params(params)


def set_rlstate(inst: Core, params: list[str]) -> None:
    inst.remote_state = keyword(single(params), ("LOCal", "REMote", "RWLock"))


def get_rlstate(inst: Core, params: list[str]) -> str:
    no_params(params)
    return inst.remote_state


def set_text(inst: Core, params: list[str]) -> None:
    text = string_param(single(params))
    if len(text) > MAX_DISPLAY_TEXT:
        text = text[:MAX_DISPLAY_TEXT]
        inst.queue_error(-223)  # the front panel shows at most 12 characters
    inst.state.system.display_text = text


def get_text(inst: Core, params: list[str]) -> str:
    no_params(params)
    return '"' + inst.state.system.display_text.replace('"', '""') + '"'


def clear_text(inst: Core, params: list[str]) -> None:
    no_params(params)
    inst.state.system.display_text = ""


def get_questionable_condition(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "+0"  # no overload, no unlocked reference: the emulated output never misbehaves


def preset(inst: Core, params: list[str]) -> None:
    no_params(params)
    inst.questionable_enable = 0


SYSTEM = Node("SYSTem", children=(
    Node("ERRor", get=get_error, children=(Node("NEXT", get=get_error),)),
    Node("VERSion", get=get_version),
    Node("BEEPer", set=beep, children=(Node("STATe", **flag("system.beeper")),)),
    Node("KLOCk", **flag("system.key_lock")),
    Node("COMMunicate", children=(Node("RLSTate", set=set_rlstate, get=get_rlstate),)),
))
DISPLAY = Node("DISPlay", **flag("system.display"), children=(
    Node("TEXT", set=set_text, get=get_text, children=(Node("CLEar", set=clear_text),)),
))
UNIT = Node("UNIT", children=(Node("ANGLe", **choice("system.angle_unit", ("DEGree", "RADian"))),))
STATUS = Node("STATus", children=(
    Node("QUEStionable", get=event_register("questionable_event"), children=(
        Node("EVENt", get=event_register("questionable_event")),
        Node("CONDition", get=get_questionable_condition),
        Node("ENABle", **register("questionable_enable", 65535)),
    )),
    Node("PRESet", set=preset),
))
