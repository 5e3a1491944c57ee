"""SYSTem, DISPlay, UNIT and STATus subsystems."""

from __future__ import annotations

from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import CommandError, string_param
from labrig.drivers.sim.e33220a.spec import Node, choice, flag, keyword, no_params, single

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


def _register_value(params: list[str]) -> int:
    text = single(params)
    try:
        value = round(float(text))
    except ValueError:
        raise CommandError(-104) from None
    if not 0 <= value <= 65535:
        raise CommandError(-222)
    return value


def get_questionable(inst: Core, params: list[str]) -> str:
    no_params(params)
    value, inst.questionable_event = inst.questionable_event, 0
    return f"{value:+d}"


def get_questionable_condition(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "+0"  # no overload, no unlocked reference: the emulated output never misbehaves


def set_questionable_enable(inst: Core, params: list[str]) -> None:
    inst.questionable_enable = _register_value(params)


def get_questionable_enable(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{inst.questionable_enable:+d}"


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
    Node("QUEStionable", get=get_questionable, children=(
        Node("EVENt", get=get_questionable),
        Node("CONDition", get=get_questionable_condition),
        Node("ENABle", set=set_questionable_enable, get=get_questionable_enable),
    )),
    Node("PRESet", set=preset),
))
