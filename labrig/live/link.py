"""Wiring an in-process run to the live view: runner hooks that also feed the page, and the served app.

The adapter subscribes to the runner through `RunnerHooks` (phases, steps, analyses, prompts). Stop delivers
SIGINT to this process, so it takes exactly the Ctrl-C path: output OFF confirmed, session `interrupted`.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import socket
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from labrig.errors import ConfigError
from labrig.live.feed import FeedLogHandler, LiveFeed
from labrig.plan import PlannedStep
from labrig.runner import RunnerHooks, StepEvent
from labrig.session.store import Session

#: Runner phases after which the output is known to be on / off again.
_OUTPUT_ON, _OUTPUT_OFF = "settle", "persist"


def stop_like_ctrl_c() -> None:
    """Send this process SIGINT: the main thread raises KeyboardInterrupt wherever it waits, as on Ctrl-C."""
    os.kill(os.getpid(), signal.SIGINT)


class PromptRace:
    """Ask at the terminal and on the page at once; the first answer wins.

    One terminal reader at a time: if the page answered first, the reader left waiting for Enter answers the
    next prompt instead of a second reader competing for the same keyboard.
    """

    def __init__(self, terminal: Callable[[str], Any], feed: LiveFeed) -> None:
        self._terminal = terminal
        self._feed = feed
        self._reader: threading.Thread | None = None
        self._current = None
        self._lock = threading.Lock()

    def __call__(self, message: str) -> None:
        prompt = self._feed.open_prompt(message)
        with self._lock:
            self._current = prompt
            if self._reader is None or not self._reader.is_alive():
                self._reader = threading.Thread(target=self._read, args=(message,), name="labrig-prompt",
                                                daemon=True)
                self._reader.start()
        try:
            prompt.wait()
        finally:
            with self._lock:
                self._current = None
            self._feed.close_prompt(prompt)

    def _read(self, message: str) -> None:
        try:
            self._terminal(message)
        except (EOFError, OSError):
            self._feed.log("warning", "the terminal has no input: answer the prompt on the live page")
            return
        with self._lock:
            current = self._current
        if current is not None:
            current.reply("", "terminal")


def live_hooks(hooks: RunnerHooks, feed: LiveFeed) -> RunnerHooks:
    """`hooks` with every callback also reported to `feed`, and prompts answerable from the page."""

    def phase(name: str, step: PlannedStep) -> None:
        if name == "configure":
            feed.set_bench(freq_hz=step.freq_hz, pzt_volts=step.volts, phase=name, step_id=step.step_id,
                           run=step.run)
        elif name in (_OUTPUT_ON, _OUTPUT_OFF):
            feed.set_bench(output_on=name == _OUTPUT_ON, phase=name)
        else:
            feed.set_bench(phase=name)
        hooks.phase(name, step)

    def on_step(event: StepEvent) -> None:
        feed.set_bench(done=event.done, total=event.total)
        hooks.on_step(event)

    def on_analysis(step_id: str, summary: dict[str, Any]) -> None:
        for warning in summary.get("warnings") or []:
            feed.log("warning", f"{step_id}: {warning}")
        if summary.get("lost_reason"):
            feed.log("warning", f"{step_id}: dot lost ({summary['lost_reason']})")
        hooks.on_analysis(step_id, summary)

    return RunnerHooks(on_step=on_step, on_analysis=on_analysis, prompt=PromptRace(hooks.prompt, feed),
                       phase=phase, analyzer=hooks.analyzer)


def reserve(live: bool, host: str, port: int) -> socket.socket | None:
    """With `--live`, bind the page's socket now (a busy port is an error before any session exists)."""
    if not live:
        return None
    try:
        from labrig.live import app  # noqa: F401 - fails here, before the sweep, if the extra is missing
        from labrig.live.server import bind
    except ImportError as exc:
        raise ConfigError(f"--live needs the live extra ({exc.name} is not installed)",
                          "install it with: pip install 'labrig[live]'") from None
    return bind(host, port)


@contextmanager
def serve_run(session: Session, hooks: RunnerHooks, sock: socket.socket | None,
              announce: Callable[[str], None]) -> Iterator[RunnerHooks]:
    """Serve the live page on `sock` (from `reserve`) for the whole run; yields the hooks the runner must use.

    Without a socket (no `--live`) the hooks pass through unchanged."""
    if sock is None:
        yield hooks
        return
    from labrig.live.app import create_app
    from labrig.live.folder import SessionFolder
    from labrig.live.server import LiveServer, is_loopback

    feed = LiveFeed(on_stop=stop_like_ctrl_c)
    token = secrets.token_urlsafe(12)
    folder = SessionFolder(session.path, with_log=False)
    server = LiveServer(create_app(folder, feed, token), sock)
    host = server.host
    handler = FeedLogHandler(feed)
    logging.getLogger("labrig").addHandler(handler)
    server.start()
    try:
        if not is_loopback(host):
            announce(f"[bold yellow]warning[/]: the live view listens on {host}: anyone who can reach this "
                     "machine can watch the sweep (Stop and prompts still need the token)")
        announce(f"live view: {server.url}  control token: [bold]{token}[/] (or open {server.url}#token={token})")
        yield live_hooks(hooks, feed)
    finally:
        logging.getLogger("labrig").removeHandler(handler)
        output_on = folder.output_state()  # the runner has switched off by now: what did the generator say?
        feed.set_bench(output_on=output_on, phase="ended")
        verdict = {False: "output OFF confirmed by read-back", True: "the output is still ON",
                   None: "output OFF not confirmed: switch the generator's output off at its front panel"}[output_on]
        feed.log("info" if output_on is False else "error", f"the run has ended ({verdict}); this page no longer "
                 "updates")
        # Let open pages fetch the final state (the stream polls every POLL_S) before the server goes.
        threading.Event().wait(0.6)
        server.stop()
