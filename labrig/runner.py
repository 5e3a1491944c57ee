"""The engine that runs a sweep plan on an open bench into a session, one durable step at a time.

Per step: configure → read back → output on → settle → record → output off → journal (fsync) → hand the
video to the analysis worker. The plan is data (`SweepPlan.steps()`); this module only executes it.
"""

from __future__ import annotations

import errno
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

from labrig.rig import Rig
from labrig.errors import LabrigError
from labrig.plan import PlannedStep, SweepPlan
from labrig.session.manifest import StepRecord, utc_now
from labrig.session.derived import refresh_derived
from labrig.session.store import Session
from labrig.worker import AnalysisWorker, StepAnalyzer, analyze_step

log = logging.getLogger(__name__)
Reposition = Literal["prompt", "auto", "never"]
#: Keep the dot this far (fraction of the frame width) from either edge.
EDGE_MARGIN = 0.08


class Terminated(BaseException):
    """SIGTERM arrived; handled like Ctrl-C (output off, session marked interrupted)."""


class DiskFull(LabrigError):
    """The session's disk is full; the step being written is not journaled and will be redone on resume."""


@dataclass
class StepEvent:
    """What the progress display is told after each step."""

    step: PlannedStep
    done: int
    total: int


@dataclass
class RunnerHooks:
    """Callbacks of the runner: progress display, the operator prompt, and test probes between phases."""

    on_step: Callable[[StepEvent], None] = lambda event: None
    on_analysis: Callable[[str, dict[str, Any]], None] = lambda step_id, summary: None
    prompt: Callable[[str], None] = lambda message: input(message)
    phase: Callable[[str, PlannedStep], None] = lambda phase, step: None
    analyzer: StepAnalyzer = analyze_step


class SweepRunner:
    """Runs the steps of `plan` that the session's journal does not hold yet."""

    def __init__(self, session: Session, bench: Rig, plan: SweepPlan, tracking: dict[str, Any],
                 reposition: Reposition = "auto", hooks: RunnerHooks | None = None) -> None:
        self.session = session
        self.bench = bench
        self.plan = plan
        self.tracking = tracking
        self.reposition = reposition
        self.hooks = hooks or RunnerHooks()
        self._order: dict[str, int] = {}  # step_id → position in this run, to age analysis results
        self._dot_x_px: tuple[int, float] | None = None  # (position of the step it came from, x)
        self._repositioned_at = -1
        self._predicted: dict[float, float] | None = None
        self._lock = threading.Lock()

    # ---- what is left to do -------------------------------------------------------------
    def remaining(self) -> list[PlannedStep]:
        done = {record.step_id for record in self.session.steps()}
        return [step for step in self.plan.steps() if step.step_id not in done]

    def unanalysed(self) -> list[StepRecord]:
        analysed = set(self.session.step_summaries(self.session.path))
        return [record for record in self.session.steps() if record.step_id not in analysed]

    # ---- the run ----------------------------------------------------------------------------
    def run(self) -> None:
        """Run to the end of the plan; on any exit the output is off and the session status says why."""
        worker = AnalysisWorker(self.tracking, analyzer=self.hooks.analyzer, on_done=self._analysed)
        try:
            with sigterm_as_exception():
                worker.warm_up()
                for record in self.unanalysed():
                    worker.submit(record.step_id, self.session.path / record.video, self.session.path / "tracks")
                todo = self.remaining()
                total = self.plan.n_steps
                done = total - len(todo)
                for position, step in enumerate(todo):
                    worker.check()
                    self._order[step.step_id] = position
                    repositioned = self._maybe_reposition(step, position)
                    record = self._record_step(step, repositioned)
                    worker.submit(step.step_id, self.session.path / record.video, self.session.path / "tracks")
                    done += 1
                    self.hooks.on_step(StepEvent(step, done, total))
                self.bench.safe_off()
                worker.drain()
            self.session.rebuild_speeds()
            self.session.set_status("complete")
        except (KeyboardInterrupt, Terminated) as exc:
            self.bench.safe_off()
            worker.close(wait=False)
            self._finish_speeds()
            self.session.set_status("interrupted", "Ctrl-C" if isinstance(exc, KeyboardInterrupt) else "SIGTERM")
            raise
        except BaseException as exc:
            self.bench.safe_off()
            worker.close(wait=False)
            self._finish_speeds()
            self._mark_failed(exc)
            raise
        finally:
            self.bench.safe_off()
            worker.close(wait=True)

    def _record_step(self, step: PlannedStep, repositioned: bool) -> StepRecord:
        bench = self.bench
        phase = self.hooks.phase
        phase("configure", step)
        readback = bench.configure(step.freq_hz, step.volts)
        stem = self.session.video_stem(step.step_id)
        phase("output_on", step)
        on_at = utc_now()
        t_on = time.monotonic()
        with self._drive_watchdog():
            bench.output_on()
            try:
                phase("settle", step)
                bench.wait(self.plan.settle_s)
                phase("record", step)
                recording = bench.camera.record(self.plan.record_s, stem)
            finally:
                confirmed = bench.output_off()
        off_at = utc_now()
        phase("persist", step)
        world = bench.world
        record = StepRecord(
            step_id=step.step_id, run=step.run, index=step.index, freq_hz=step.freq_hz, volts=step.volts,
            attempt=int(stem.name.rsplit(".a", 1)[1]), generator_vpp=bench.amplifier.generator_vpp_for(step.volts),
            readback_freq_hz=readback.freq_hz, readback_vpp=readback.vpp, readback_load_ohm=readback.load_ohm,
            output_on_utc=on_at, output_off_utc=off_at, drive_on_s=time.monotonic() - t_on,
            output_off_confirmed=confirmed, video=self.session.relative(recording.path),
            video_sha256=recording.sha256, video_format=recording.format, frames=recording.frames,
            fps=recording.fps, sim_true_speed_mm_s=world.last_true_speed_mm_s if world else None,
            repositioned_before=repositioned,
        )
        try:
            self.session.append_step(record)
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                raise DiskFull(f"the disk holding {self.session.path} is full; step {step.step_id} was not saved",
                               "free some space, then run labrig resume SESSION (finished steps are kept)") from None
            raise
        phase("journaled", step)
        return record

    @contextmanager
    def _drive_watchdog(self) -> Iterator[None]:
        """Switch the output off if one step keeps it on longer than the bench allows."""
        limit = self.bench.config.safety.max_drive_on_s
        tripped = threading.Event()

        def trip() -> None:
            tripped.set()
            log.error("drive-on time limit of %g s reached: switching the output off", limit)
            self.bench.safe_off()

        timer = threading.Timer(limit, trip)
        timer.daemon = True
        timer.start()
        try:
            yield
        finally:
            timer.cancel()
        if tripped.is_set():
            raise LabrigError(f"a step kept the output on longer than safety.max_drive_on_s = {limit:g} s",
                              "check the camera (a slow recording holds the drive on) or raise the limit")

    # ---- analysis results and repositioning ---------------------------------------------------
    def _analysed(self, step_id: str, summary: dict[str, Any]) -> None:
        last_x = summary.get("last_x_px")
        position = self._order.get(step_id)
        if isinstance(last_x, (int, float)) and position is not None:
            with self._lock:
                if position > self._repositioned_at and (self._dot_x_px is None or position > self._dot_x_px[0]):
                    self._dot_x_px = (position, float(last_x))
        refresh_derived(self.session)  # speeds.csv current after every analysed step
        self.hooks.on_analysis(step_id, summary)

    def _maybe_reposition(self, step: PlannedStep, position: int) -> bool:
        """Put the robot back before a step that could carry the dot out of view; True if it was."""
        if self.reposition == "never":
            return False
        width = self.bench.config.camera.width
        world = self.bench.world
        if world is not None:
            x, steps_ahead = world.dot_x_px(), 1
        else:
            with self._lock:
                known = self._dot_x_px
            if known is None:
                return False
            # the latest analysis may be a few steps old: budget the travel of every step since
            x, steps_ahead = known[1], position - known[0]
        reach = self._expected_travel_px(step) * max(1, steps_ahead)
        if width * EDGE_MARGIN < x - reach and x + reach < width * (1 - EDGE_MARGIN):
            return False
        if self.reposition == "prompt" or world is None:
            self.hooks.prompt(f"The dot is near the frame edge (x = {x:.0f} px of {width}). Put the robot back "
                              "in the middle of the field of view, then press Enter to continue... ")
        if world is not None:
            world.reposition()  # on the sim bench the "operator" always puts the robot back
        with self._lock:
            self._repositioned_at = position
            self._dot_x_px = None
        return True

    def _expected_travel_px(self, step: PlannedStep) -> float:
        """How far the dot may move in this step: twice the predicted speed plus a margin, or a generous guess."""
        if self._predicted is None:
            self._predicted = self.session.predicted_by_frequency()
        predicted = self._predicted.get(round(step.freq_hz, 3))
        speed = 2 * abs(predicted) + 2.0 if predicted is not None and predicted == predicted else 50.0
        seconds = self.plan.settle_s + self.plan.record_s
        return speed * seconds * self.bench.config.camera.px_per_mm

    # ---- closing --------------------------------------------------------------------------
    def _finish_speeds(self) -> None:
        try:
            self.session.rebuild_speeds()
        except Exception as exc:  # noqa: BLE001 - the journal stays the source of truth
            log.warning("could not rebuild speeds.csv: %s", exc)

    def _mark_failed(self, exc: BaseException) -> None:
        try:
            self.session.set_status("failed", f"{type(exc).__name__}: {exc}")
        except Exception as inner:  # noqa: BLE001 - e.g. the disk is full; the journal still holds the truth
            log.error("could not mark the session failed: %s", inner)


@contextmanager
def sigterm_as_exception() -> Iterator[None]:
    """Turn SIGTERM into `Terminated` in the main thread, so the output-off path runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


__all__ = ["DiskFull", "RunnerHooks", "StepEvent", "SweepRunner", "Terminated"]
