"""The runner's event stream: typed events, subscribers served on one thread, a cancel token and prompts
that the terminal or any other subscriber (e.g. a web page) may answer, the first answer winning.

Every event is a pydantic model with a `kind`; `encode(event)` gives one JSON line with no NaN/Infinity
(non-finite numbers become the strings "NaN", "Infinity", "-Infinity", as pydantic's `strings` mode writes
them), so a browser's `JSON.parse` reads it; `decode_nonfinite` turns those strings back into floats.
"""

from __future__ import annotations

import _thread
import json
import logging
import math
import queue
import signal
import threading
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from enum import Enum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from labrig.errors import LabrigError

log = logging.getLogger(__name__)

def utc_now() -> datetime:
    return datetime.now(UTC)


NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class Phase(str, Enum):  # noqa: UP042 (StrEnum would change str(), which events and messages print)
    """Where a step is; the order of a step's phases is the order listed."""

    CONFIGURE = "configure"
    OUTPUT_ON = "output_on"
    SETTLE = "settle"
    RECORD = "record"
    VERIFY = "verify"
    PERSIST = "persist"
    JOURNALED = "journaled"


SafeState = Literal["off_confirmed", "off_not_confirmed", "never_switched_on"]


class _Event(BaseModel):
    model_config = ConfigDict(frozen=True, ser_json_inf_nan="strings", arbitrary_types_allowed=True)

    t_utc: datetime = Field(default_factory=utc_now)
    session: str = ""


class _StepEvent(_Event):
    step_id: str


class _MessageEvent(_Event):
    message: str


class RunStarted(_Event):
    kind: Literal["run_started"] = "run_started"
    total: int
    done: int
    volts: float
    start_hz: float
    stop_hz: float


class StepStarted(_StepEvent):
    kind: Literal["step_started"] = "step_started"
    run: int
    freq_hz: float
    volts: float
    done: int
    total: int


class PhaseChanged(_StepEvent):
    kind: Literal["phase"] = "phase"
    phase: Phase


class OutputOn(_StepEvent):
    """The output switched on; the values are the generator's read-backs, not what was asked for."""

    kind: Literal["output_on"] = "output_on"
    freq_hz: float
    vpp: float
    load_ohm: float = Field(description="OUTP:LOAD? read back, ohm (inf: high impedance)")


class OutputOff(_Event):
    kind: Literal["output_off"] = "output_off"
    step_id: str | None = None
    confirmed: bool = Field(description="OUTP? read back 0 after OUTP OFF")


class RecordingSaved(_StepEvent):
    """A recording verified and on disk (before the step is journaled)."""

    kind: Literal["recording_saved"] = "recording_saved"
    video: str = Field(description="path relative to the session folder")
    frames: int
    sha256: str


class StepJournaled(_StepEvent):
    kind: Literal["step_journaled"] = "step_journaled"
    run: int
    freq_hz: float
    done: int
    total: int


class AnalysisDone(_StepEvent):
    kind: Literal["analysis_done"] = "analysis_done"
    run: int | None = None
    freq_hz: float | None = None
    speed_mm_s: float | None = None
    speed_se_mm_s: float | None = None
    flags: list[str] = Field(default_factory=list, description="quality warnings and the lost reason, if any")
    last_x_px: float | None = None


class PromptReply:
    """The reply channel of one prompt: the first `answer` wins, later ones are ignored (and say so)."""

    def __init__(self) -> None:
        self._done = threading.Event()
        self._lock = threading.Lock()
        self.text: str | None = None
        self.source: str | None = None

    def answer(self, text: str = "", source: str = "terminal") -> bool:
        """Answer the prompt; True if this answer was the first."""
        with self._lock:
            if self._done.is_set():
                return False
            self.text, self.source = text, source
            self._done.set()
            return True

    @property
    def answered(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)


class Prompt(_Event):
    kind: Literal["prompt"] = "prompt"
    prompt_id: str = Field(default_factory=lambda: uuid.uuid4().hex[:12])
    message: str
    choices: dict[str, str] = Field(default_factory=dict, description="answer → its button's label; empty: any "
                                    "answer (e.g. Enter) continues")
    details: dict[str, str] = Field(default_factory=dict, description="what the operator is asked to check, label "
                                    "→ value, shown beside the message")
    reply: PromptReply = Field(default_factory=PromptReply, exclude=True)


class Declined(LabrigError):
    """The operator answered a confirmation prompt with no: the run ends before anything is switched on."""


class PromptAnswered(_Event):
    kind: Literal["prompt_answered"] = "prompt_answered"
    prompt_id: str
    source: str


class RunWarning(_MessageEvent):
    kind: Literal["warning"] = "warning"


class RunError(_MessageEvent):
    kind: Literal["error"] = "error"
    error_type: str


class RunFinished(_Event):
    kind: Literal["run_finished"] = "run_finished"
    status: Literal["complete", "interrupted", "failed"]
    detail: str | None = None
    safe_state: SafeState


Event = Annotated[RunStarted | StepStarted | PhaseChanged | OutputOn | OutputOff | RecordingSaved | StepJournaled
                  | AnalysisDone | Prompt | PromptAnswered | RunWarning | RunError | RunFinished,
                  Field(discriminator="kind")]
EVENT_ADAPTER: TypeAdapter[Any] = TypeAdapter(Event)
Subscriber = Callable[[Any], None]


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float replaced by its string ("NaN", "Infinity", "-Infinity")."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def dumps_safe(value: Any, **kwargs: Any) -> str:
    """JSON text a browser accepts: non-finite numbers as strings, `allow_nan=False` to be sure."""
    return json.dumps(json_safe(value), allow_nan=False, default=str, **kwargs)


def decode_nonfinite(value: Any) -> Any:
    """Inverse of `json_safe`: the strings "NaN", "Infinity", "-Infinity" back to floats (old files with bare
    NaN/Infinity tokens are read by `json.loads` already)."""
    if isinstance(value, str) and value in NON_FINITE:
        return NON_FINITE[value]
    if isinstance(value, dict):
        return {key: decode_nonfinite(item) for key, item in value.items()}
    if isinstance(value, list):
        return [decode_nonfinite(item) for item in value]
    return value


def encode(event: _Event) -> str:
    """One JSON line for `event` (no NaN/Infinity tokens; the prompt's reply channel is left out)."""
    return event.model_dump_json()


def decode(line: str) -> Any:
    """An event from a line written by `encode` (a prompt read back has a fresh, unanswered channel)."""
    return EVENT_ADAPTER.validate_json(line)


class Cancelled(KeyboardInterrupt):
    """The run was stopped through its `CancelToken` (e.g. a Stop button): handled exactly like Ctrl-C."""


class CancelToken:
    """Stop a run from any thread: the run's main thread is interrupted as by Ctrl-C, with `reason` kept."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason: str | None = None
        self._target: int | None = None

    def bind_to_current_thread(self) -> None:
        """The runner calls this from the thread that runs the sweep (the main thread, for signals)."""
        self._target = threading.get_ident()

    @property
    def cancelled(self) -> bool:
        return self._event.is_set()

    def cancel(self, reason: str = "stopped") -> bool:
        """Request the stop; True the first time. The sweep's thread gets a SIGINT-like interrupt."""
        if self._event.is_set():
            return False
        self.reason = reason
        self._event.set()
        if self._target == threading.main_thread().ident and threading.get_ident() != self._target:
            _thread.interrupt_main(signal.SIGINT)
        return True

    def raise_if_cancelled(self) -> None:
        if self._event.is_set():
            raise Cancelled(self.reason or "stopped")


class EventBus:
    """Delivers published events to every subscriber, in order, on one dispatcher thread.

    A subscriber that raises is logged and dropped from nothing: it keeps receiving later events, and the run
    goes on (display and live view are never allowed to stop the sweep). `flush()` waits until every event
    published so far was delivered.
    """

    def __init__(self, session: str = "") -> None:
        self.session = session
        self._subscribers: list[Subscriber] = []
        self._queue: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.cancel = CancelToken()
        self.finished: RunFinished | None = None  # the run's verdict, once published

    def subscribe(self, subscriber: Subscriber) -> Subscriber:
        with self._lock:
            self._subscribers.append(subscriber)
        return subscriber

    def unsubscribe(self, subscriber: Subscriber) -> None:
        with self._lock:
            if subscriber in self._subscribers:
                self._subscribers.remove(subscriber)

    def publish(self, event: _Event) -> _Event:
        """Queue `event` for the subscribers (filling in the session name); returns it."""
        if not event.session and self.session:
            event = event.model_copy(update={"session": self.session})
        if isinstance(event, RunFinished):
            self.finished = event
        self._ensure_thread()
        self._queue.put(event)
        return event

    def flush(self, timeout: float = 5.0) -> None:
        if self._thread is None:
            return
        done = threading.Event()
        self._queue.put(done)
        done.wait(timeout)

    def close(self, timeout: float = 5.0) -> None:
        """Deliver what is queued, then stop the dispatcher."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join(timeout)
        self._thread = None

    def ask(self, message: str, poll_s: float = 0.1, *, choices: dict[str, str] | None = None,
            details: dict[str, str] | None = None) -> PromptReply:
        """Publish a prompt and wait for its first answer from any subscriber (Ctrl-C and Stop still work);
        `choices` and `details` are shown on the live page (see `Prompt`)."""
        prompt = self.publish(Prompt(message=message, choices=choices or {}, details=details or {}))
        assert isinstance(prompt, Prompt)
        while not prompt.reply.wait(poll_s):
            self.cancel.raise_if_cancelled()
        self.publish(PromptAnswered(prompt_id=prompt.prompt_id, source=prompt.reply.source or "?"))
        return prompt.reply

    def _ensure_thread(self) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._dispatch, name="labrig-events", daemon=True)
                self._thread.start()

    def _dispatch(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            with self._lock:
                subscribers = list(self._subscribers)
            for subscriber in subscribers:
                try:
                    subscriber(item)
                except Exception as exc:  # noqa: BLE001 - a display must never stop the sweep
                    log.warning("event subscriber %r failed on %s: %s", subscriber, item.kind, exc)


class EventLog:
    """A subscriber that appends every event (JSON-safe) to a file, e.g. `events.jsonl` in the session, so a
    reader in another process (the read-only live view) can follow the run."""

    def __init__(self, path) -> None:
        self.path = path

    def __call__(self, event: _Event) -> None:
        try:
            with open(self.path, "a", encoding="utf-8") as handle:
                handle.write(encode(event) + "\n")
        except OSError as exc:  # e.g. the disk is full: the journal, not this log, is the record
            log.warning("could not append to %s: %s", self.path, exc)


__all__ = ["AnalysisDone", "Cancelled", "CancelToken", "Declined", "Event", "EventBus", "EventLog", "OutputOff",
           "OutputOn", "Phase", "PhaseChanged", "Prompt", "PromptAnswered", "PromptReply", "RecordingSaved",
           "RunError", "RunFinished", "RunStarted", "RunWarning", "SafeState", "StepJournaled", "StepStarted",
           "decode", "decode_nonfinite", "dumps_safe", "encode", "json_safe"]
