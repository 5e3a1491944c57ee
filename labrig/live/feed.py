"""The in-process part of the live view: a subscriber of the runner's event bus, plus the page's Stop and answers.

The bus delivers events on its own thread; the web server reads `snapshot()`s from its threads. Every change
bumps `version`, which the page's event stream watches.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, Protocol

from labrig.live.fold import RunView


class Reply(Protocol):
    """A prompt's reply channel (`labrig.events.PromptReply`): the first answer wins."""

    def answer(self, text: str = "", source: str = "terminal") -> bool: ...


class LiveFeed:
    """Thread-safe run view for the page; call it with each bus event. `on_stop` ends the run like Ctrl-C."""

    def __init__(self, on_stop: Callable[[str], Any] | None = None) -> None:
        self._lock = threading.Lock()
        self._on_stop = on_stop
        self._view = RunView()
        self._replies: dict[str, Reply] = {}
        self._stop_requested = False
        self.version = 0

    # ---- the bus side ------------------------------------------------------------------------
    def __call__(self, event: Any) -> None:
        data = event.model_dump(mode="json")
        with self._lock:
            if data.get("kind") == "prompt":
                self._replies = {data["prompt_id"]: event.reply}
            self._view.apply(data)
            self.version += 1

    def log(self, level: str, message: str) -> None:
        with self._lock:
            self._view.note({"t_utc": datetime.now(UTC).isoformat()}, level, message)
            self.version += 1

    # ---- the page side (the app checks the token first) ----------------------------------------
    def answer(self, prompt_id: str, text: str = "") -> bool:
        """Answer the open prompt from the page; False if it is not open (answered already, or unknown).
        A prompt with choices (e.g. the gain confirmation's yes/no) takes only one of them (else ValueError)."""
        with self._lock:
            prompt = self._view.prompt if self._view.prompt and self._view.prompt["id"] == prompt_id else None
            reply = self._replies.get(prompt_id) if prompt else None
        if prompt and prompt["choices"] and text not in prompt["choices"]:
            raise ValueError(f"answer {text!r} is not one of {', '.join(prompt['choices'])}")
        return reply is not None and reply.answer(text, "live view")

    def request_stop(self) -> bool:
        """Ask the run to stop like Ctrl-C; False if a stop was already requested."""
        with self._lock:
            if self._stop_requested:
                return False
            self._stop_requested = True
        self.log("warning", "Stop pressed on the live view: switching the output off and ending the sweep")
        if self._on_stop is not None:
            self._on_stop("Stop on the live view")
        return True

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"bench": dict(self._view.bench), "log": list(self._view.log), "prompt": self._view.prompt,
                    "stop_requested": self._stop_requested, "version": self.version}
