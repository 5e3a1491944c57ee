"""IEEE 488.2 common commands: identity, reset, status registers, operation complete, triggers, storage."""

from __future__ import annotations

from labrig.drivers.sim.e33220a import memory, trigger
from labrig.drivers.sim.e33220a.core import ESR_OPC, Core
from labrig.drivers.sim.e33220a.spec import Handlers, action, answer, event_register, flag, no_params, register
from labrig.drivers.sim.e33220a.state import Settings

#: How long *OPC?/*WAI wait at most for a burst under way (the client would time out anyway).
OPC_WAIT_LIMIT_S = 10.0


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


#: Common command -> its handlers ("set" for the command, "get" for the query), as a tree node takes them.
COMMON: dict[str, Handlers] = {
    "*IDN": {"get": answer(lambda inst: f"{inst.identity}")}, "*RST": {"set": reset}, "*CLS": {"set": clear_status},
    "*OPC": {"set": set_opc, "get": get_opc}, "*WAI": {"set": action(wait_pending)},
    "*ESE": register("ese", 255), "*ESR": {"get": event_register("esr")},
    "*SRE": register("sre", 255, mask=~64),  # bit 6 (the summary) cannot be enabled
    "*STB": {"get": answer(lambda inst: f"{inst.status_byte():+d}")}, "*PSC": flag("psc", core=True),
    "*TRG": {"set": action(trigger.bus_trigger)},
    "*TST": {"get": answer("+0")},  # self-test passed
    "*OPT": {"get": answer("0")},  # no options installed
    "*SAV": {"set": memory.save}, "*RCL": {"set": memory.recall},
}
