"""Background tracking of recorded steps in a separate process, so recording never waits for analysis."""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable

from labrig.errors import LabrigError


class AnalysisCrashed(LabrigError):
    """The analysis worker died or failed unexpectedly; the sweep is stopped with the output off."""


def analyze_step(video: str, options: dict[str, Any], tracks_dir: str, step_id: str) -> dict[str, Any]:
    """Track one step's video, write `tracks/<step_id>.csv|.json` atomically, and return the summary.

    A video the tracker cannot use (unreadable, no dot) gives a summary with NaN speed and the reason,
    not an exception: the step stays recorded and can be re-analysed later.
    """
    from labrig.analysis.errors import AnalysisError
    from labrig.analysis.tracking import TrackOptions, analyze_video, format_track_csv
    from labrig.atomic import write_text_atomic
    from labrig.events import dumps_safe

    out = Path(tracks_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        result = analyze_video(Path(video), TrackOptions(**options))
    except AnalysisError as exc:
        summary = {"speed_mm_s": math.nan, "speed_se_mm_s": math.nan, "paper_speed_mm_s": math.nan,
                   "frames": 0, "frames_found": 0, "direction": None, "lost_reason": str(exc), "warnings": []}
    else:
        summary = result.summary.model_dump(mode="json")
        found = result.track[result.track["found"].astype(bool)]
        summary["last_x_px"] = float(found["x_px"].iloc[-1]) if len(found) else None
        write_text_atomic(out / f"{step_id}.csv", format_track_csv(result.track))
    summary["video"] = Path(video).name
    write_text_atomic(out / f"{step_id}.json", dumps_safe(summary, indent=2))
    return summary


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


StepAnalyzer = Callable[[str, dict[str, Any], str, str], dict[str, Any]]


class AnalysisWorker:
    """One worker process tracking videos in submission order; a crash is reported, never swallowed."""

    def __init__(self, options: dict[str, Any], analyzer: StepAnalyzer = analyze_step,
                 on_done: Callable[[str, dict[str, Any]], None] | None = None) -> None:
        self._options = options
        self._analyzer = analyzer
        self._on_done = on_done
        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=watch_parent, initargs=(os.getpid(),))
        self._futures: dict[str, Future] = {}
        self._failure: BaseException | None = None
        self._lock = threading.Lock()

    def warm_up(self) -> None:
        """Start the worker process and import the tracker before recording begins, so the start-up does
        not compete with the first step's recording."""
        self._pool.submit(warm_up).result()

    def submit(self, step_id: str, video: Path, tracks_dir: Path) -> None:
        self.check()
        future = self._pool.submit(self._analyzer, str(video), self._options, str(tracks_dir), step_id)
        future.add_done_callback(lambda f, sid=step_id: self._done(sid, f))
        with self._lock:
            self._futures[step_id] = future

    def _done(self, step_id: str, future: Future) -> None:
        if future.cancelled():  # the run is being abandoned; the step is analysed on resume
            return
        exc = future.exception()
        if exc is not None:
            with self._lock:
                self._failure = self._failure or exc
            return
        if self._on_done is not None:
            self._on_done(step_id, future.result())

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
            futures = list(self._futures.values())
        for future in futures:
            try:
                future.result()
            except Exception as exc:  # noqa: BLE001 - raised below as AnalysisCrashed; Ctrl-C passes through
                with self._lock:
                    self._failure = self._failure or exc
        self.check()

    def close(self, wait: bool = True) -> None:
        """Shut the pool down; when abandoning (`wait=False`) its worker is terminated too, so the exit never
        waits on an analysis nobody will read."""
        processes = list(getattr(self._pool, "_processes", {}).values())  # no public way before Python 3.14
        self._pool.shutdown(wait=wait, cancel_futures=not wait)
        if not wait:
            for process in processes:
                if process.is_alive():
                    process.terminate()
