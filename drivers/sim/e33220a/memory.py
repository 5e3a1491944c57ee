"""State storage (*SAV, *RCL, MEMory) and arbitrary waveform memory (DATA, FORMat:BORDer)."""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence

from labrig.drivers.sim.e33220a.core import (
    BUILT_IN_ARBS,
    MAX_ARB_POINTS,
    NONVOLATILE_SLOTS,
    STORAGE_LOCATIONS,
    Core,
)
from labrig.drivers.sim.e33220a.parsing import CommandError, nr3, string_param, upper
from labrig.drivers.sim.e33220a.spec import Node, choice, flag, no_params, single

_ARB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,11}")
_STATE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,11}")
DAC_FULL_SCALE = 8191


# ----- state storage -------------------------------------------------------------------------------

def location(text: str | None) -> int:
    """A storage location 0..4 (-109 if missing, -222 if out of range, -104 if not a number)."""
    if text is None or text == "":
        raise CommandError(-109)
    try:
        value = float(text)
    except ValueError:
        raise CommandError(-104) from None
    if value != int(value) or not 0 <= value < STORAGE_LOCATIONS:
        raise CommandError(-222)
    return int(value)


def save(inst: Core, params: list[str]) -> None:
    inst.stored[location(single(params))] = inst.state.copy()


def recall(inst: Core, params: list[str]) -> None:
    """*RCL n: restore a stored state; the output relay keeps its present state (see docs)."""
    slot = location(single(params))
    if slot not in inst.stored:
        raise CommandError(810)
    was_on = inst.state.output.on
    inst.state = inst.stored[slot].copy()
    inst.state.output.on = was_on


def set_state_name(inst: Core, params: list[str]) -> None:
    if not params or len(params) > 2:
        raise CommandError(-109 if not params else -108)
    slot = location(params[0])
    name = string_param(params[1]) if len(params) == 2 and params[1].startswith(('"', "'")) else (
        params[1] if len(params) == 2 else "")
    if name and not _STATE_NAME.fullmatch(name):
        raise CommandError(-224)
    inst.stored_names[slot] = name or ("AUTO_RECALL" if slot == 0 else f"STATE_{slot}")


def get_state_name(inst: Core, params: list[str]) -> str:
    return f'"{inst.stored_names[location(single(params))]}"'


def delete_state(inst: Core, params: list[str]) -> None:
    slot = location(single(params))
    if slot not in inst.stored:
        raise CommandError(810)
    del inst.stored[slot]


def get_state_valid(inst: Core, params: list[str]) -> str:
    return "1" if location(single(params)) in inst.stored else "0"


def get_state_count(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{STORAGE_LOCATIONS:+d}"


MEMORY = Node("MEMory", children=(
    Node("STATe", children=(
        Node("NAME", set=set_state_name, get=get_state_name),
        Node("DELete", set=delete_state),
        Node("RECall", children=(Node("AUTO", **flag("auto_recall", core=True)),)),
        Node("VALid", get=get_state_valid),
    )),
    Node("NSTates", get=get_state_count),
))


# ----- arbitrary waveforms -------------------------------------------------------------------------

def _store_volatile(inst: Core, values: list[float]) -> None:
    if not 1 <= len(values) <= MAX_ARB_POINTS:
        raise CommandError(-223 if values else -109)
    inst.arb.volatile = tuple(values)


def _target(params: list[str]) -> list[str]:
    if not params:
        raise CommandError(-109)
    if upper(params[0]) not in ("VOLATILE", "VOLATILE,"):
        raise CommandError(-224)
    return params[1:]


def data_float(inst: Core, params: list[str]) -> None:
    """DATA VOLATILE, <v1>, <v2>, …: points from -1 to +1."""
    values = [_float(text) for text in _target(params)]
    if any(not -1.0 <= value <= 1.0 for value in values):
        raise CommandError(-222)
    _store_volatile(inst, values)


def data_dac(inst: Core, params: list[str]) -> None:
    """DATA:DAC VOLATILE, <binary block> | <n1>, <n2>, …: integers from -8191 to +8191."""
    rest = _target(params)
    codes: Sequence[float]
    if len(rest) == 1 and rest[0].startswith("#"):
        codes = _block_codes(rest[0], inst.state.system.byte_order)
    else:
        codes = [_float(text) for text in rest]
        if any(code != int(code) for code in codes):
            raise CommandError(-104)
    if any(not -DAC_FULL_SCALE <= code <= DAC_FULL_SCALE for code in codes):
        raise CommandError(-222)
    _store_volatile(inst, [code / DAC_FULL_SCALE for code in codes])


def _block_codes(block: str, byte_order: str) -> list[int]:
    """A definite-length arbitrary block `#<n><length><bytes>` of 16-bit integers."""
    if len(block) < 2 or block[1] not in "123456789":
        raise CommandError(-161)
    digits = int(block[1])
    header = 2 + digits
    if not (block[2:header].isascii() and block[2:header].isdigit()):
        raise CommandError(-161)
    length = int(block[2:header])
    payload = block[header:].encode("latin-1", "replace")
    if len(payload) != length:
        raise CommandError(-161)
    if length % 2:
        raise CommandError(800)
    fmt = ("<" if byte_order == "SWAP" else ">") + "h" * (length // 2)
    return list(struct.unpack(fmt, payload))


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise CommandError(-104) from None


def copy_arb(inst: Core, params: list[str]) -> None:
    if not params or len(params) > 2:
        raise CommandError(-109 if not params else -108)
    name = upper(params[0])
    if len(params) == 2 and upper(params[1]) != "VOLATILE":
        raise CommandError(-224)  # the only copy source is VOLATILE
    if name == "VOLATILE":
        raise CommandError(788)
    if name in BUILT_IN_ARBS:
        raise CommandError(782)
    if not _ARB_NAME.fullmatch(name):
        raise CommandError(-224)
    if inst.arb.volatile is None:
        raise CommandError(785)
    if name not in inst.arb.user and len(inst.arb.user) >= NONVOLATILE_SLOTS:
        raise CommandError(781)
    inst.arb.user[name] = inst.arb.volatile


def delete_arb(inst: Core, params: list[str]) -> None:
    name = upper(single(params))
    if name in BUILT_IN_ARBS:
        raise CommandError(786)
    if inst.arb.points(name) is None:
        raise CommandError(785)
    if name == inst.state.source.user_waveform and inst.state.source.function == "USER":
        raise CommandError(787)
    if name == "VOLATILE":
        inst.arb.volatile = None
    else:
        del inst.arb.user[name]


def delete_all(inst: Core, params: list[str]) -> None:
    no_params(params)
    if inst.state.source.function == "USER" and inst.state.source.user_waveform not in BUILT_IN_ARBS:
        raise CommandError(787)
    inst.arb.volatile = None
    inst.arb.user.clear()


def _quoted(names: list[str]) -> str:
    return ",".join(f'"{name}"' for name in names) if names else '""'


def get_catalog(inst: Core, params: list[str]) -> str:
    no_params(params)
    return _quoted(inst.arb.catalog())


def get_user_catalog(inst: Core, params: list[str]) -> str:
    no_params(params)
    return _quoted(sorted(inst.arb.user))


def get_free(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{NONVOLATILE_SLOTS - len(inst.arb.user):+d}"


def _attribute(measure):
    def query(inst: Core, params: list[str]) -> str:
        name = upper(single(params, required=False) or inst.state.source.user_waveform)
        points = inst.arb.points(name)
        if points is None:
            raise CommandError(785)
        return measure(points)
    return query


def _crest(points: tuple[float, ...]) -> str:
    rms = (sum(p * p for p in points) / len(points)) ** 0.5
    return nr3(max(abs(p) for p in points) / rms if rms else 0.0)


DATA = Node("DATA", set=data_float, children=(
    Node("DAC", set=data_dac),
    Node("COPY", set=copy_arb),
    Node("DELete", set=delete_arb, children=(Node("ALL", set=delete_all),)),
    Node("CATalog", get=get_catalog),
    Node("NVOLatile", children=(Node("CATalog", get=get_user_catalog), Node("FREE", get=get_free))),
    Node("ATTRibute", children=(
        Node("AVERage", get=_attribute(lambda p: nr3(sum(p) / len(p)))),
        Node("CFACtor", get=_attribute(_crest)),
        Node("POINts", get=_attribute(lambda p: f"{len(p):+d}")),
        # on the Guide's 0 to +1.0 scale (+1.0: the waveform spans the full ±1 DAC range)
        Node("PTPeak", get=_attribute(lambda p: nr3((max(p) - min(p)) / 2))),
    )),
))
FORMAT = Node("FORMat", children=(Node("BORDer", **choice("system.byte_order", ("NORMal", "SWAPped"))),))
