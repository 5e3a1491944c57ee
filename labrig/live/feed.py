"""The in-process part of the live view: bench state, the event log, the open prompt and the Stop request.

The runner side (see `labrig.live.link`) writes into a `LiveFeed` from its own threads; the web server reads
snapshots of it. Every change bumps `version`, which the event stream watches.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections import deque
from collections.abc import Callable
from datetime import datetime, timezone
from typing import Any

#: Events kept for the page's log.
LOG_SIZE = 200


class Prompt:
    """A question to the operator that the terminal and the page may both answer; the first answer wins."""

    def __init__(self, prompt_id: str, message: str) -> None:
        self.id = prompt_id
        self.message = message
        self.answer: str | None = None
        self.answered_by: str | None = None
        self._done = threading.Event()
        self._lock = threading.Lock()

    def reply(self, text: str, source: str) -> bool:
        """Answer the prompt; False if it was already answered."""
        with self._lock:
            if self._done.is_set():
                return False
            self.answer, self.answered_by = text, source
            self._done.set()
            return True

    @property
    def answered(self) -> bool:
        return self._done.is_set()

    def wait(self) -> str:
        """Block until answered; short waits keep the main thread responsive to Ctrl-C and Stop."""
        while not self._done.wait(0.2):
            pass
        return self.answer or ""


class LiveFeed:
    """Thread-safe store of what only the running process knows; `snapshot()` is JSON-ready."""

    def __init__(self, on_stop: Callable[[], None] | None = None) -> None:
        self._lock = threading.Lock()
        self._on_stop = on_stop
        self._ids = itertools.count(1)
        self._log: deque[dict[str, Any]] = deque(maxlen=LOG_SIZE)
        self._bench: dict[str, Any] = {}  # only what the runner has said; the folder fills in the rest
        self._prompt: Prompt | None = None
        self._stop_requested_by: str | None = None
        self.version = 0

    # ---- written by the runner side --------------------------------------------------------
    def set_bench(self, **fields: Any) -> None:
        with self._lock:
            self._bench.update(fields)
            self.version += 1

    def log(self, level: str, message: str) -> None:
        entry = {"t": datetime.now(timezone.utc).strftime("%H:%M:%S"), "level": level, "message": message}
        with self._lock:
            self._log.append(entry)
            self.version += 1

    def open_prompt(self, message: str) -> Prompt:
        prompt = Prompt(f"p{next(self._ids)}", message)
        with self._lock:
            self._prompt = prompt
            self.version += 1
        self.log("prompt", message.strip())
        return prompt

    def close_prompt(self, prompt: Prompt) -> None:
        with self._lock:
            if self._prompt is prompt:
                self._prompt = None
            self.version += 1
        if prompt.answered_by:
            self.log("info", f"prompt answered from the {prompt.answered_by}")

    # ---- written by the page (token checked by the app) ----------------------------------------
    def answer(self, prompt_id: str, text: str = "") -> bool:
        """Answer the open prompt from the page; False if it is not open (answered already, or unknown)."""
        with self._lock:
            prompt = self._prompt
        if prompt is None or prompt.id != prompt_id:
            return False
        return prompt.reply(text, "live view")

    def request_stop(self) -> bool:
        """Ask the run to stop like Ctrl-C; False if a stop was already requested."""
        with self._lock:
            if self._stop_requested_by is not None:
                return False
            self._stop_requested_by = "live view"
            self.version += 1
        self.log("warning", "Stop pressed on the live view: switching the output off and ending the sweep")
        if self._on_stop is not None:
            self._on_stop()
        return True

    # ---- read by the server ------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            prompt = self._prompt
            return {
                "bench": dict(self._bench),
                "log": list(self._log),
                "prompt": {"id": prompt.id, "message": prompt.message} if prompt and not prompt.answered else None,
                "stop_requested": self._stop_requested_by is not None,
                "version": self.version,
            }


class FeedLogHandler(logging.Handler):
    """Copies the application's warnings and errors (e.g. the drive-on watchdog) into the page's event log."""

    def __init__(self, feed: LiveFeed) -> None:
        super().__init__(level=logging.WARNING)
        self._feed = feed

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._feed.log(record.levelname.lower(), record.getMessage())
        except Exception:  # noqa: BLE001 - logging must never break the run
            self.handleError(record)


