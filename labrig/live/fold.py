"""The runner's event stream folded into what the page shows: bench state, the event log, the open prompt.

Both views use it: the in-process view applies each event as the bus delivers it, the read-only view the
lines of the session's `events.jsonl` as they are appended (events as JSON dicts in both cases).
"""

from __future__ import annotations

from collections import deque
from typing import Any

#: Events kept for the page's log.
LOG_SIZE = 200
_SAFE_STATE = {"off_confirmed": "output OFF confirmed by read-back",
               "never_switched_on": "the output was never switched on",
               "off_not_confirmed": "output OFF NOT confirmed: switch the generator's output off at its front panel"}


class RunView:
    """The latest bench state and event log of a run, built from its events in order."""

    def __init__(self) -> None:
        self.bench: dict[str, Any] = {}  # only what the events said; the folder fills in the rest
        self.log: deque[dict[str, str]] = deque(maxlen=LOG_SIZE)
        self.prompt: dict[str, Any] | None = None

    def apply(self, event: dict[str, Any]) -> None:
        handler = getattr(self, "_" + str(event.get("kind")), None)
        if handler is not None:
            handler(event)

    def note(self, event: dict[str, Any], level: str, message: str) -> None:
        self.log.append({"t": str(event.get("t_utc", ""))[11:19], "level": level, "message": message})

    # ---- one method per event kind (labrig.events) -----------------------------------------
    def _run_started(self, e: dict[str, Any]) -> None:
        self.bench.update(done=e["done"], total=e["total"], output_on=False)
        self.note(e, "info", f"run started: {e['done']} of {e['total']} steps already recorded")

    def _step_started(self, e: dict[str, Any]) -> None:
        self.bench.update(step_id=e["step_id"], run=e["run"], freq_hz=e["freq_hz"], pzt_volts=e["volts"],
                          phase=None)

    def _phase(self, e: dict[str, Any]) -> None:
        self.bench["phase"] = e["phase"]

    def _output_on(self, e: dict[str, Any]) -> None:
        self.bench.update(output_on=True, freq_hz=e["freq_hz"], generator_vpp=e["vpp"])

    def _output_off(self, e: dict[str, Any]) -> None:
        self.bench["output_on"] = False if e["confirmed"] else None
        if not e["confirmed"]:
            self.note(e, "error", "OUTP OFF sent but not confirmed by read-back")

    def _step_journaled(self, e: dict[str, Any]) -> None:
        self.bench["done"] = e["done"]
        self.note(e, "info", f"recorded {e['step_id']} (run {e['run']}, {e['freq_hz'] / 1e3:g} kHz): "
                  f"{e['done']} of {e['total']}")

    def _analysis_done(self, e: dict[str, Any]) -> None:
        for flag in e.get("flags") or []:
            self.note(e, "warning", f"{e['step_id']}: {flag}")

    def _prompt(self, e: dict[str, Any]) -> None:
        self.prompt = {"id": e["prompt_id"], "message": e["message"], "choices": e.get("choices") or {},
                       "details": e.get("details") or {}}
        self.note(e, "prompt", e["message"].strip())

    def _prompt_answered(self, e: dict[str, Any]) -> None:
        if self.prompt and self.prompt["id"] == e["prompt_id"]:
            self.prompt = None
        self.note(e, "info", f"prompt answered from the {e['source']}")

    def _warning(self, e: dict[str, Any]) -> None:
        self.note(e, "warning", e["message"])

    def _error(self, e: dict[str, Any]) -> None:
        self.note(e, "error", f"{e['error_type']}: {e['message']}")

    def _run_finished(self, e: dict[str, Any]) -> None:
        self.prompt = None
        self.bench.update(output_on=False if e["safe_state"] != "off_not_confirmed" else None, phase=None)
        detail = f" ({e['detail']})" if e.get("detail") else ""
        level = "error" if e["safe_state"] == "off_not_confirmed" else "info"
        self.note(e, level, f"run ended: {e['status']}{detail}; {_SAFE_STATE.get(e['safe_state'], '')}")
