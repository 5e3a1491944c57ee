"""The engine that runs a sweep plan on an open bench into a session, one durable step at a time.

Per step: configure → read back → output on → settle → record → check the generator → output off → verify
the video → journal (fsync) → hand the video to the analysis worker. Everything it does is published as typed
events (`labrig.events`) to any number of subscribers; the plan is data, this module only executes it.
"""

from __future__ import annotations

import errno
import logging
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal, Protocol

from labrig import events as ev
from labrig.errors import LabrigError
from labrig.integrity import check_record, set_aside, verify_recording
from labrig.plan import PlannedStep, SweepPlan
from labrig.reanalysis import track_video
from labrig.rig import FRONT_PANEL, Rig
from labrig.safety.signals import Terminated, deferred, describe, shielded, termination_guard
from labrig.session.derived import refresh_derived
from labrig.session.manifest import StepRecord, utc_now
from labrig.session.store import Session
from labrig.worker import AnalysisWorker, StepAnalyzer

log = logging.getLogger(__name__)
Reposition = Literal["prompt", "auto", "never"]
#: Keep the dot this far (fraction of the frame width) from either edge.
EDGE_MARGIN = 0.08
#: Bytes kept aside in the session folder so that the final status can be saved on a full disk.
SPACE_RESERVE_BYTES = 1 << 20
SPACE_RESERVE = ".space-reserve"
#: A camera or verification error with less than this free on the session's disk is reported as a full disk.
NEARLY_FULL_BYTES = 4 << 20


#: A settle longer than planned by more than max(this, the settle itself) voids the step (it is redone).
STRETCH_SLACK_S = 1.0
#: How often a stretched step is recorded again at once before the run fails (resume then redoes it).
STRETCH_REDOS = 2


class StretchedStep(LabrigError):
    """The drive stayed on longer than planned before the recording (a frozen or overloaded process)."""


class DiskFull(LabrigError):
    """The session's disk is full; the step being written is not journaled and will be redone on resume."""


@dataclass
class StepEvent:
    """What the progress display is told after each step (kept for callers of `RunnerHooks.on_step`)."""

    step: PlannedStep
    done: int
    total: int


def _ask_terminal(message: str) -> None:
    input(message)


@dataclass
class RunnerHooks:
    """Callbacks of the runner, kept beside the event stream: `phase` is a synchronous probe called on the
    runner's own thread (tests use it to inject faults); the others are adapted to event subscribers."""

    on_step: Callable[[StepEvent], None] | None = None
    on_analysis: Callable[[str, dict[str, Any]], None] | None = None
    prompt: Callable[[str], None] | None = _ask_terminal
    phase: Callable[[str, PlannedStep], None] = lambda phase, step: None
    analyzer: StepAnalyzer = track_video

    def subscribe_to(self, bus: ev.EventBus, plan: SweepPlan) -> None:
        steps = {step.step_id: step for step in plan.steps()}
        if self.on_step is not None:
            on_step = self.on_step

            def step_done(event: Any) -> None:
                if isinstance(event, ev.StepJournaled):  # an adaptive plan's later rounds are not in plan.steps()
                    step = steps.get(event.step_id) or PlannedStep(run=event.run, index=-1, freq_hz=event.freq_hz,
                                                                   volts=plan.volts)
                    on_step(StepEvent(step, event.done, event.total))

            bus.subscribe(step_done)
        if self.on_analysis is not None:
            on_analysis = self.on_analysis

            def analysed(event: Any) -> None:
                if isinstance(event, ev.AnalysisDone):
                    on_analysis(event.step_id, event.model_dump())

            bus.subscribe(analysed)
        if self.prompt is not None:
            bus.subscribe(prompt_answerer(self.prompt, "terminal"))


def prompt_answerer(ask: Callable[[str], Any], source: str) -> ev.Subscriber:
    """A subscriber that answers each prompt with `ask(message)` on its own thread (so a blocking `input()`
    never holds up the other subscribers); a prompt already answered elsewhere is left alone."""

    def on_event(event: Any) -> None:
        if not isinstance(event, ev.Prompt):
            return

        def answer() -> None:
            reply = ask(event.message)
            event.reply.answer("" if reply is None else str(reply), source)

        threading.Thread(target=answer, daemon=True, name=f"labrig-prompt-{source}").start()

    return on_event


class StepSource(Protocol):
    """Where an adaptive plan's steps come from (`labrig.adaptive_plan.AdaptiveSource`)."""

    def steps(self) -> list[PlannedStep]: ...

    def extend(self) -> tuple[Any, list[PlannedStep]] | None: ...


class SweepRunner:
    """Runs the steps of `plan` that the session's journal does not hold yet (or holds with a damaged video).

    With a `source` (an adaptive plan), once every decided step is recorded and analysed the source decides
    the next round from the data (journaled before it runs), until it says the plan is complete."""

    def __init__(self, session: Session, bench: Rig, plan: SweepPlan, tracking: dict[str, Any],
                 reposition: Reposition = "auto", hooks: RunnerHooks | None = None,
                 bus: ev.EventBus | None = None, source: StepSource | None = None) -> None:
        self.session = session
        self.bench = bench
        self.plan = plan
        self.tracking = tracking
        self.reposition = reposition
        self.hooks = hooks or RunnerHooks()
        self.bus = bus or ev.EventBus(session.path.name)
        self._order: dict[str, int] = {}  # step_id → position in this run, to age analysis results
        self._dot_x_px: tuple[int, float] | None = None  # (position of the step it came from, x)
        self._repositioned_at = -1
        self._predicted: dict[float, float] | None = None
        self._lock = threading.Lock()
        self.source = source
        self._steps = {step.step_id: step for step in self.planned()}
        self.bus.subscribe(self._on_event)

    # ---- what is left to do -------------------------------------------------------------
    def planned(self) -> list[PlannedStep]:
        """Every step decided so far (the fixed plan's, or the adaptive rounds journaled in plan.jsonl)."""
        return self.plan.steps() if self.source is None else self.source.steps()

    def remaining(self) -> list[PlannedStep]:
        done = {record.step_id for record in self.session.steps()}
        return [step for step in self.planned() if step.step_id not in done]

    def unanalysed(self) -> list[StepRecord]:
        summaries = self.session.step_summaries(self.session.path)
        return [record for record in self.session.steps()
                if summaries.get(record.step_id, {}).get("video") != record.video.rsplit("/", 1)[-1]]

    def set_aside_damaged(self) -> list[str]:
        """Verify every journaled video; a missing or changed one is set aside and its step is redone."""
        redo = []
        for record in self.session.steps():
            problem = check_record(self.session.path, record)
            if problem is None:
                continue
            set_aside(self.session.path, record)
            self.session.void_step(record, problem)
            self._warn(f"step {record.step_id}: {problem}; it is recorded again")
            redo.append(record.step_id)
        return redo

    # ---- the run ----------------------------------------------------------------------------
    def run(self) -> None:
        """Run to the end of the plan; on any exit the output is off (or the operator is told it is not known
        to be) and the session status says why."""
        worker = AnalysisWorker(self.tracking, analyzer=self.hooks.analyzer, on_done=self._analysed)
        self.bus.cancel.bind_to_current_thread()
        try:
            with termination_guard():
                self._run_steps(worker)
                self.bench.safe_off()
                worker.drain()
        except (KeyboardInterrupt, Terminated) as exc:
            how = self.bus.cancel.reason if self.bus.cancel.cancelled else describe(exc)
            self._close("interrupted", how, worker)
            raise
        except BaseException as exc:
            self._close("failed", f"{type(exc).__name__}: {exc}", worker, exc)
            raise
        else:
            self._close("complete", None, worker)

    def _run_steps(self, worker: AnalysisWorker) -> None:
        worker.warm_up()
        self.set_aside_damaged()
        for record in self.unanalysed():
            with deferred():
                worker.submit(record.step_id, self.session.video_path(record), self.session.tracks_dir())
        todo = self.remaining()
        total = self.plan.n_steps  # an adaptive plan's most (its budget in every repeat)
        done = len(self.session.steps())
        self.bus.publish(ev.RunStarted(total=total, done=done, volts=self.plan.volts, start_hz=self.plan.start_hz,
                                       stop_hz=self.plan.stop_hz))
        position = 0
        while True:
            done, position = self._run_todo(worker, todo, done, total, position)
            if self.source is None:
                return
            worker.drain()  # every step analysed: the next round is decided on all the data so far
            self.bus.cancel.raise_if_cancelled()
            added = self.source.extend()  # output off meanwhile; a torn journal line is decided again on resume
            if added is None:
                return
            entry, new_steps = added
            self._steps.update({step.step_id: step for step in new_steps})
            self.bus.publish(ev.StepsPlanned(round=entry.round, placements=[
                {"freq_hz": p.freq_hz, "rule": p.rule} for p in entry.placements], total=len(self._steps)))
            todo = self.remaining()

    def _run_todo(self, worker: AnalysisWorker, todo: list[PlannedStep], done: int, total: int,
                  position: int) -> tuple[int, int]:
        """Record `todo` in order; returns the steps done and the next position in this run."""
        for step in todo:
            worker.check()
            self.bus.cancel.raise_if_cancelled()
            self._order[step.step_id] = position
            self.bus.publish(ev.StepStarted(step_id=step.step_id, run=step.run, freq_hz=step.freq_hz,
                                            volts=step.volts, done=done, total=total))
            repositioned = self._maybe_reposition(step, position)
            record = self._record_until_unstretched(step, repositioned)
            done += 1
            position += 1
            self.bus.publish(ev.StepJournaled(step_id=step.step_id, run=step.run, freq_hz=step.freq_hz, done=done,
                                              total=total))
            with deferred():
                worker.submit(step.step_id, self.session.video_path(record), self.session.tracks_dir())
        return done, position

    def _record_until_unstretched(self, step: PlannedStep, repositioned: bool) -> StepRecord:
        """Record the step; one whose settle was stretched (a frozen or overloaded process) is set aside and
        recorded again, up to `STRETCH_REDOS` times."""
        for redo in range(STRETCH_REDOS + 1):
            try:
                return self._record_step(step, repositioned)
            except StretchedStep as exc:
                if redo == STRETCH_REDOS:
                    raise LabrigError(str(exc).removesuffix("; the step is not kept") +
                                      f"; {STRETCH_REDOS + 1} attempts in a row",
                                      "close what loads the PC, then labrig resume SESSION redoes the step") from None
                self._warn(f"{exc}; it is recorded again")
        raise AssertionError("unreachable")

    def _phase(self, phase: ev.Phase, step: PlannedStep) -> None:
        self.bus.publish(ev.PhaseChanged(step_id=step.step_id, phase=phase))
        self.hooks.phase(phase.value, step)

    def _record_step(self, step: PlannedStep, repositioned: bool) -> StepRecord:
        bench = self.bench
        self._phase(ev.Phase.CONFIGURE, step)
        readback = bench.configure(step.freq_hz, step.volts)
        stem, attempt = self.session.next_video(step.step_id)
        self._phase(ev.Phase.OUTPUT_ON, step)
        on_at = utc_now()
        t_on = time.monotonic()
        bench.arm_recording(self.plan.record_s, stem, self.plan.settle_s)
        with self._drive_watchdog():
            link_opens = bench.link_opens()
            bench.output_on()
            self.bus.publish(ev.OutputOn(step_id=step.step_id, freq_hz=readback.freq_hz, vpp=readback.vpp,
                                         load_ohm=readback.load_ohm))
            switched_off: list[tuple[bool, datetime, float]] = []

            def drive_off() -> None:  # the last frame is in: the drive goes off while the files are written
                bench.check_state(readback, link_opens)
                switched_off.append((bench.output_off(), utc_now(), time.monotonic()))

            phase_at: dict[str, float] = {}

            def on_phase(name: str) -> None:
                phase_at.setdefault(name, time.monotonic())
                self._phase(ev.Phase(name), step)

            try:
                recording = bench.settle_and_record(self.plan.settle_s, on_phase, drive_off)
            except BaseException as exc:
                self.bus.publish(ev.OutputOff(step_id=step.step_id, confirmed=bench.safe_off()))
                full = self._disk_full(exc, step)
                if full is not None:
                    raise full from exc
                raise
            confirmed, off_at, t_off = switched_off[0]
        self.bus.publish(ev.OutputOff(step_id=step.step_id, confirmed=confirmed))
        self._phase(ev.Phase.VERIFY, step)
        cam = bench.config.camera
        try:
            verify_recording(recording, self.plan, cam.width, cam.height, cam.fps)
        except Exception as exc:
            full = self._disk_full(exc, step)
            if full is not None:
                raise full from exc
            raise
        video = self.session.relative(recording.path)
        self.bus.publish(ev.RecordingSaved(step_id=step.step_id, video=video, frames=recording.frames,
                                           sha256=recording.sha256))
        self._phase(ev.Phase.PERSIST, step)
        record = StepRecord(
            step_id=step.step_id, run=step.run, index=step.index, freq_hz=step.freq_hz, volts=step.volts,
            attempt=attempt, generator_vpp=bench.amplifier.generator_vpp_for(step.volts),
            readback_freq_hz=readback.freq_hz, readback_vpp=readback.vpp, readback_load_ohm=readback.load_ohm,
            output_on_utc=on_at, output_off_utc=off_at, drive_on_s=t_off - t_on,
            output_off_confirmed=confirmed, video=video,
            video_sha256=recording.sha256, video_format=recording.format, frames=recording.frames,
            fps=recording.fps, sim_true_speed_mm_s=bench.surroundings.true_speed_mm_s(),
            repositioned_before=repositioned, camera_start_on=bench.config.camera.start_on,
        )
        settled_s = phase_at.get("record", t_off) - t_on
        if settled_s > self.plan.settle_s + max(STRETCH_SLACK_S, self.plan.settle_s):
            set_aside(self.session.path, record)
            raise StretchedStep(f"step {step.step_id}: the drive was on {settled_s:.2f} s before the recording "
                                f"instead of the planned {self.plan.settle_s:g} s settle (was labrig frozen or the "
                                "PC overloaded?); the step is not kept")
        try:
            self.session.append_step(record)
        except OSError as exc:
            full = self._disk_full(exc, step)
            if full is not None:
                raise full from None
            raise
        self._phase(ev.Phase.JOURNALED, step)
        return record

    def _disk_full(self, exc: BaseException, step: PlannedStep) -> DiskFull | None:
        """The documented disk-full error if `exc` came from a full disk: an ENOSPC anywhere in its chain, or a
        camera/verification error while the session's disk has (almost) nothing free."""
        seen: BaseException | None = exc
        full = False
        while seen is not None and not full:
            full = isinstance(seen, OSError) and seen.errno == errno.ENOSPC
            seen = seen.__cause__ or seen.__context__
        if not full and isinstance(exc, Exception):
            try:
                full = shutil.disk_usage(self.session.path).free < self._nearly_full_bytes()
            except Exception:  # noqa: BLE001 - only a better message is at stake
                full = False
        if not full:
            return None
        return DiskFull(f"the disk holding {self.session.path} is full; step {step.step_id} was not saved",
                        "free some space, then run labrig resume SESSION (finished steps are kept)")

    def _nearly_full_bytes(self) -> int:
        """Free space below which a failed or short recording is put down to the disk: less than two more
        recordings of this plan (as the dry run estimates them) and `NEARLY_FULL_BYTES`."""
        from labrig.cameras import bytes_per_frame

        cam = self.bench.config.camera
        return NEARLY_FULL_BYTES + int(2 * self.plan.record_s * cam.fps * bytes_per_frame(cam))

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
        self.bench.arm_guard(limit)  # the guard process holds the limit even if this process freezes or dies
        timer.start()
        overrun = LabrigError(f"a step kept the output on longer than safety.max_drive_on_s = {limit:g} s",
                              "check the camera (a slow recording holds the drive on) or raise the limit")

        def over() -> bool:
            if self.bench.guard_tripped():
                log.error("the drive guard process switched the output off at the %g s limit (was labrig frozen?)",
                          limit)
                tripped.set()
            return tripped.is_set()

        try:
            yield
        except Exception as exc:  # e.g. the state check sees the output the watchdog switched off
            if over():
                raise overrun from exc
            raise
        finally:
            timer.cancel()
            self.bench.disarm_guard()
        if over():
            raise overrun

    # ---- analysis results and repositioning ---------------------------------------------------
    def _analysed(self, step_id: str, summary: dict[str, Any]) -> None:
        """The worker's callback (on the pool's thread): refreshes speeds.csv, so every subscriber that hears of
        the analysis finds it in the table already, then publishes; subscribers run on the bus thread."""
        refresh_derived(self.session)  # logs, never raises: the journal and tracks/ stay the record
        step = self._steps.get(step_id)
        flags = [str(w) for w in summary.get("warnings") or []]
        if summary.get("lost_reason"):
            flags.append(str(summary["lost_reason"]))
        self.bus.publish(ev.AnalysisDone(
            step_id=step_id, run=step.run if step else None, freq_hz=step.freq_hz if step else None,
            speed_mm_s=_number(summary.get("speed_mm_s")), speed_se_mm_s=_number(summary.get("speed_se_mm_s")),
            flags=flags, last_x_px=_number(summary.get("last_x_px"))))

    def _on_event(self, event: Any) -> None:
        if not isinstance(event, ev.AnalysisDone):
            return
        if event.last_x_px is None:
            return
        position = self._order.get(event.step_id)
        if position is None:
            return
        with self._lock:
            if position > self._repositioned_at and (self._dot_x_px is None or position > self._dot_x_px[0]):
                self._dot_x_px = (position, event.last_x_px)

    def _maybe_reposition(self, step: PlannedStep, position: int) -> bool:
        """Put the robot back before a step that could carry the dot out of view; True if it was."""
        if self.reposition == "never":
            return False
        width = self.bench.config.camera.width
        surroundings = self.bench.surroundings
        seen = surroundings.dot_x_px()
        if seen is not None:
            x, steps_ahead = seen, 1
        else:
            with self._lock:
                known = self._dot_x_px
            if known is None:
                return False
            # the latest analysis may be a few steps old: budget the travel of every step since
            x, steps_ahead = known[1], position - known[0]
        reach = self._expected_travel_px(step) * max(1, steps_ahead)
        if self.reposition == "auto" and surroundings.puts_back_unattended:
            # free to do: keep the dot in the middle third, since a robot may outrun its prediction (the model's
            # peak is not the robot's; the sim's paper-calibrated robots peak 4 kHz below the nominal model)
            reach = max(reach, width / 3)
        if width * EDGE_MARGIN < x - reach and x + reach < width * (1 - EDGE_MARGIN):
            return False
        surroundings.put_back(self.bus.ask, f"The dot (x = {x:.0f} px of {width}) may leave the view: the next "
                              f"step{'s' if steps_ahead > 1 else ''} can carry it about {reach:.0f} px. Put the "
                              "robot back in the middle of the field of view, then press Enter to continue... ",
                              always_ask=self.reposition == "prompt")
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
    def _close(self, status: str, detail: str | None, worker: AnalysisWorker,
               exc: BaseException | None = None) -> None:
        """Output off first, then the worker, the derived table and the status: signals are absorbed meanwhile."""
        with shielded():
            confirmed = self.bench.safe_off()
            self.bus.publish(ev.OutputOff(confirmed=confirmed))
            worker.close(wait=status == "complete")
            if exc is not None:
                self.bus.publish(ev.RunError(message=str(exc), error_type=type(exc).__name__))
            late: Exception | None = None
            if status == "complete":
                try:
                    self.session.rebuild_speeds()
                except Exception as error:  # noqa: BLE001 - e.g. a full disk: the session is not complete
                    late, status, detail = error, "failed", f"could not rebuild speeds.csv: {error}"
            else:
                self._finish_speeds()
            finish(self.session, self.bus, self.bench.safe_state, status, detail)
        if late is not None:
            raise late

    def _warn(self, message: str) -> None:
        log.warning(message)
        self.bus.publish(ev.RunWarning(message=message))

    def _finish_speeds(self) -> None:
        try:
            self.session.rebuild_speeds()
        except Exception as exc:  # noqa: BLE001 - the journal stays the source of truth
            log.warning("could not rebuild speeds.csv: %s", exc)


def finish(session: Session, bus: ev.EventBus, safe_state: str, status: str, detail: str | None) -> None:
    """Mark the session (using the space reserve if the disk is full) and publish `run_finished`."""
    full = detail
    if safe_state == "off_not_confirmed":  # the status says so only when it is not the expected OFF
        full = f"{detail}; {FRONT_PANEL}" if detail else FRONT_PANEL
    try:
        mark_status(session, status, full)
    finally:
        bus.publish(ev.RunFinished(status=status, detail=full, safe_state=safe_state))
        bus.flush()


def reserve_space(session: Session) -> None:
    """Keep `SPACE_RESERVE_BYTES` allocated in the session, released only to save the status on a full disk."""
    path = session.path / SPACE_RESERVE
    if path.exists():
        return
    try:
        with open(path, "wb") as handle:
            handle.write(b"\0" * SPACE_RESERVE_BYTES)
            handle.flush()
    except OSError as exc:
        path.unlink(missing_ok=True)
        log.warning("could not reserve space to mark the session on a full disk: %s", exc)


def mark_status(session: Session, status: str, detail: str | None) -> None:
    """`set_status`, retried once after releasing the space reserve if the disk is full; never raises for a
    full disk (the journal stays the truth, and resume completes the session)."""
    for attempt in (1, 2):
        try:
            session.set_status(status, detail)  # type: ignore[arg-type]
            break
        except OSError as exc:
            if exc.errno != errno.ENOSPC or attempt == 2:
                log.error("could not mark the session %s: %s", status, exc)
                if exc.errno != errno.ENOSPC:
                    raise
                return
            (session.path / SPACE_RESERVE).unlink(missing_ok=True)
        except Exception as exc:  # noqa: BLE001 - e.g. a damaged manifest: the journal still holds the truth
            log.error("could not mark the session %s: %s", status, exc)
            return
    if status == "complete":
        (session.path / SPACE_RESERVE).unlink(missing_ok=True)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


__all__ = ["DiskFull", "RunnerHooks", "StepEvent", "SweepRunner", "Terminated", "finish", "mark_status",
           "prompt_answerer", "reserve_space"]
