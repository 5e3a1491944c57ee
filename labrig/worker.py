"""Background tracking of recorded steps on an executor, so recording never waits for analysis.

The executor (by default one spawned process from `labrig.executor.spawn_pool`) only tracks and returns the
result; this process writes every track file, with the same writer as `analyze`, so a step's files are
identical whichever executor tracked it.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

from labrig.errors import LabrigError
from labrig.executor import spawn_pool
from labrig.reanalysis import TrackedStep, track_video, write_tracked


class AnalysisCrashed(LabrigError):
    """The analysis worker died or failed unexpectedly; the sweep is stopped with the output off."""


#: How often a worker process checks that its parent is still alive.
PARENT_POLL_S = 0.5


def watch_parent(parent_pid: int) -> None:
    """Pool initializer: exit this worker as soon as the labrig process that started it is gone (SIGKILL, crash),
    so no worker — and with it no multiprocessing resource tracker, which exits when its last user does — is
    left behind. The parent's death shows as a changed parent pid (the orphan is re-parented)."""
    import os
    import signal

    for signum in (signal.SIGINT, signal.SIGHUP, signal.SIGQUIT):  # the terminal's signals are the parent's
        signal.signal(signum, signal.SIG_IGN)  # to handle: it then shuts this worker down
    if os.getppid() != parent_pid:
        os._exit(0)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="labrig-parent-watch").start()


def warm_up() -> None:
    """Import the tracker (and load its compiled kernels) so the first step's analysis starts at once."""
    import labrig.analysis.tracking  # noqa: F401


#: (video path, tracking options, step id) -> the tracked step; runs on the executor, so it must be picklable.
StepAnalyzer = Callable[[str, dict[str, Any], str], TrackedStep]


class AnalysisWorker:
    """Tracks step videos on an executor (one spawned process by default) in submission order and writes the
    results here; a crash is reported, never swallowed."""

    def __init__(self, options: dict[str, Any], analyzer: StepAnalyzer = track_video,
                 on_done: Callable[[str, dict[str, Any]], None] | None = None,
                 executor: Executor | None = None) -> None:
        self._options = options
        self._analyzer = analyzer
        self._on_done = on_done
        self._pool = executor or spawn_pool(1, initializer=watch_parent, initargs=(os.getpid(),))
        self._futures: dict[str, Future] = {}
        self._written: dict[str, threading.Event] = {}  # set once a step's files are written (or it failed)
        self._failure: BaseException | None = None
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()  # held while a result is written; close() takes it to stop writes
        self._closed = False

    def warm_up(self) -> None:
        """Start the worker process and import the tracker before recording begins, so the start-up does
        not compete with the first step's recording."""
        self._pool.submit(warm_up).result()

    def submit(self, step_id: str, video: Path, tracks_dir: Path) -> None:
        self.check()
        written = threading.Event()
        future = self._pool.submit(self._analyzer, str(video), self._options, step_id)
        with self._lock:
            self._futures[step_id] = future
            self._written[step_id] = written
        future.add_done_callback(functools.partial(self._done_callback, step_id, Path(tracks_dir), written))

    def _done_callback(self, step_id: str, tracks_dir: Path, written: threading.Event, future: Future) -> None:
        self._done(step_id, tracks_dir, future, written)

    def _done(self, step_id: str, tracks_dir: Path, future: Future, written: threading.Event) -> None:
        """Write the step's track files here (one writer), then report its summary."""
        try:
            with self._write_lock:
                if future.cancelled() or self._closed:  # the run was abandoned; the step is analysed on resume
                    return
                try:
                    step = future.result()
                    write_tracked(tracks_dir, step)
                except BaseException as exc:  # noqa: BLE001 - kept and raised as AnalysisCrashed by check()/drain()
                    with self._lock:
                        self._failure = self._failure or exc
                    return
                if self._on_done is not None:
                    self._on_done(step_id, step.summary)
        finally:
            written.set()

    def check(self) -> None:
        """Raise `AnalysisCrashed` if any analysis so far failed."""
        with self._lock:
            failure = self._failure
        if failure is not None:
            raise AnalysisCrashed(f"the analysis worker failed ({type(failure).__name__}: {failure})",
                                  "the recorded steps are safe; fix the cause and run labrig resume SESSION")

    def drain(self) -> None:
        """Wait for every submitted analysis, then raise if any failed."""
        with self._lock:
            pending = [(self._futures[k], self._written[k]) for k in self._futures]
        for future, written in pending:
            try:
                future.result()
            except Exception as exc:  # noqa: BLE001 - raised below as AnalysisCrashed; Ctrl-C passes through
                with self._lock:
                    self._failure = self._failure or exc
            while not written.wait(0.2):  # the callback writes the files; a timeout keeps Ctrl-C responsive
                pass
        self.check()

    def close(self, wait: bool = True) -> None:
        """Shut the pool down; when abandoning (`wait=False`) its worker is terminated too, so the exit never
        waits on an analysis nobody will read."""
        processes = list((getattr(self._pool, "_processes", None) or {}).values())  # no public way before 3.14
        if not wait:
            with self._write_lock:  # a write under way finishes; none starts after this (a resume redoes them)
                self._closed = True
        self._pool.shutdown(wait=wait, cancel_futures=not wait)
        self._closed = True
        if not wait:
            for process in processes:
                if process.is_alive():
                    process.terminate()
            for process in processes:
                process.join(timeout=2.0)
            # the pool's own threads notice the dead worker and stop; joined here, not at interpreter shutdown,
            # where a queue thread still writing to a closed pipe prints a traceback
            self._pool.shutdown(wait=True)
