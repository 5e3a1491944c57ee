"""APPLy: function, frequency, amplitude and offset in one command; it also switches the output ON."""

from __future__ import annotations

from labrig.drivers.sim.e33220a import source
from labrig.drivers.sim.e33220a.core import Core
from labrig.drivers.sim.e33220a.parsing import (
    FREQUENCY,
    LEVEL_SUFFIXES,
    VOLTS,
    CommandError,
    limit_word,
    nr3,
    number,
    split_number,
)
from labrig.drivers.sim.e33220a.spec import Handler, Node, no_params

DEFAULT_APPLY_VPP = 0.2  # DEF amplitude: 100 mVpp into 50 Ω


def _precheck(params: list[str]) -> None:
    """Raise the command error a parameter list would cause before anything changes."""
    if len(params) > 3:
        raise CommandError(-108)
    if any(not text for text in params):
        raise CommandError(-109)
    for text, units in zip(params, (FREQUENCY, None, VOLTS)):
        if limit_word(text) is not None:
            continue
        if units is None:
            value, suffix = split_number(text)
            if suffix not in LEVEL_SUFFIXES:
                raise CommandError(-131)
        else:
            number(text, units)


def _apply(inst: Core, function: str, params: list[str]) -> None:
    """Common APPLy sequence (User's Guide): trigger source IMM, modulation/sweep/burst off, autorange on."""
    _precheck(params)
    state = inst.state
    state.trigger.source = "IMM"
    state.source.mode = "CONT"
    state.source.range_auto = True
    source.set_function(inst, [function])
    if params and function not in ("NOIS", "DC"):
        source.set_frequency(inst, params[:1])
    if len(params) >= 3:
        state.source.emf_offset_v = 0.0  # amplitude first with no offset, then the offset it allows
    if len(params) >= 2 and function != "DC":
        state.source.emf_vpp = source.level_value(inst, params[1], DEFAULT_APPLY_VPP) / inst.display_factor()
    if len(params) >= 3:
        source.set_offset(inst, params[2:3])
    inst.set_output(True)


def _shape(function: str) -> Handler:
    def handler(inst: Core, params: list[str]) -> None:
        _apply(inst, function, params)
    handler.__name__ = f"apply_{function.lower()}"
    return handler


def get_apply(inst: Core, params: list[str]) -> str:
    """APPLy?: `"SIN +1.000000000000000E+03,+1.000000000000000E-01,+0.000000000000000E+00"`."""
    no_params(params)
    state = inst.state.source
    amplitude = source.unit_from_vpp(inst, source.displayed_vpp(inst))
    offset = state.emf_offset_v * inst.display_factor()
    return f'"{state.function} {nr3(state.frequency_hz)},{nr3(amplitude)},{nr3(offset)}"'


APPLY = Node("APPLy", get=get_apply, children=tuple(
    Node(keyword, set=_shape(short)) for keyword, short in (
        ("SINusoid", "SIN"), ("SQUare", "SQU"), ("RAMP", "RAMP"), ("PULSe", "PULS"), ("NOISe", "NOIS"),
        ("DC", "DC"), ("USER", "USER"))
))
