"""IEEE 488.2 common commands: identity, reset, status registers, operation complete, triggers, storage."""

from __future__ import annotations

from labrig.drivers.sim.e33220a import memory, trigger
from labrig.drivers.sim.e33220a.core import ESR_OPC, Core
from labrig.drivers.sim.e33220a.parsing import CommandError, boolean
from labrig.drivers.sim.e33220a.spec import Handler, no_params, single
from labrig.drivers.sim.e33220a.state import Settings

#: How long *OPC?/*WAI wait at most for a burst under way (the client would time out anyway).
OPC_WAIT_LIMIT_S = 10.0


def get_idn(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{inst.identity}"


def reset(inst: Core, params: list[str]) -> None:
    """*RST: factory settings, output off; the error queue, status enables and remote state survive."""
    no_params(params)
    inst.set_output(False)
    inst.state = Settings()
    inst.recorder.event(inst.clock(), "reset", "*RST")


def clear_status(inst: Core, params: list[str]) -> None:
    no_params(params)
    inst.errors.entries.clear()
    inst.esr = 0
    inst.questionable_event = 0


def wait_pending(inst: Core) -> None:
    """Block until a burst under way has ended (operation complete), bounded."""
    trigger.update_regime(inst)
    now = inst.clock()
    remaining = inst.recorder.busy_until(now) - now
    if remaining > 0:
        inst.sleep(min(remaining, OPC_WAIT_LIMIT_S))


def set_opc(inst: Core, params: list[str]) -> None:
    no_params(params)
    wait_pending(inst)
    inst.esr |= ESR_OPC


def get_opc(inst: Core, params: list[str]) -> str:
    no_params(params)
    wait_pending(inst)
    return "1"


def wait(inst: Core, params: list[str]) -> None:
    no_params(params)
    wait_pending(inst)


def _register(params: list[str]) -> int:
    text = single(params)
    try:
        value = round(float(text))
    except ValueError:
        raise CommandError(-104) from None
    if not 0 <= value <= 255:
        raise CommandError(-222)
    return value


def set_ese(inst: Core, params: list[str]) -> None:
    inst.ese = _register(params)


def get_ese(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{inst.ese:+d}"


def get_esr(inst: Core, params: list[str]) -> str:
    no_params(params)
    value, inst.esr = inst.esr, 0
    return f"{value:+d}"


def set_sre(inst: Core, params: list[str]) -> None:
    inst.sre = _register(params) & ~64  # bit 6 cannot be enabled


def get_sre(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{inst.sre:+d}"


def get_stb(inst: Core, params: list[str]) -> str:
    no_params(params)
    return f"{inst.status_byte():+d}"


def set_psc(inst: Core, params: list[str]) -> None:
    inst.psc = boolean(single(params))


def get_psc(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "1" if inst.psc else "0"


def trg(inst: Core, params: list[str]) -> None:
    no_params(params)
    trigger.bus_trigger(inst)


def get_tst(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "+0"  # self-test passed


def get_opt(inst: Core, params: list[str]) -> str:
    no_params(params)
    return "0"


#: Common command -> (set handler, query handler).
COMMON: dict[str, tuple[Handler | None, Handler | None]] = {
    "*IDN": (None, get_idn),
    "*RST": (reset, None),
    "*CLS": (clear_status, None),
    "*OPC": (set_opc, get_opc),
    "*WAI": (wait, None),
    "*ESE": (set_ese, get_ese),
    "*ESR": (None, get_esr),
    "*SRE": (set_sre, get_sre),
    "*STB": (None, get_stb),
    "*PSC": (set_psc, get_psc),
    "*TRG": (trg, None),
    "*TST": (None, get_tst),
    "*OPT": (None, get_opt),
    "*SAV": (memory.save, None),
    "*RCL": (memory.recall, None),
}
