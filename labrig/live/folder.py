"""What a session folder alone says about a sweep: status, progress, measured points, model curve, latest step.

This is the whole state of the read-only view (`labrig live SESSION`), which may watch a sweep another process
is writing: every file is read as the runner leaves it (journal lines are whole or skipped, the rest is written
atomically), and the folder is re-read only when one of its files changed.
"""

from __future__ import annotations

import json
import math
import re
import statistics
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.errors import SessionError
from labrig.events import decode_nonfinite
from labrig.live.fold import RunView
from labrig.session.manifest import SessionManifest, StepRecord
from labrig.session.store import JOURNAL, MANIFEST, PREDICTIONS, Session

PROTOCOL_LOG = "protocol.log"
EVENTS = "events.jsonl"
#: How many event-log lines the page shows.
LOG_LINES = 60
_SWITCH = re.compile(r">> OUTP (?P<state>ON|OFF)\s*$", re.MULTILINE)
_READBACK = re.compile(r">> OUTP\?\s*\n[^\n]*<< (?P<value>\S+)")


@dataclass
class _Cache:
    signature: tuple = ()
    state: dict[str, Any] = field(default_factory=dict)
    summaries: dict[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)
    model: dict[str, Any] | None = None


class SessionFolder:
    """Reads a session folder into the live page's state; cheap to call often (re-reads only what changed)."""

    def __init__(self, path: Path, with_events: bool = True) -> None:
        self.session = Session.open(path)
        self.with_events = with_events
        self._cache = _Cache()
        self._events = RunView()
        self._events_offset = 0
        self._lock = threading.Lock()

    @property
    def path(self) -> Path:
        return self.session.path

    def signature(self) -> tuple:
        """Sizes and modification times of the files the state comes from: equal signatures, equal state.

        The run's events (and the protocol log) count only for the read-only view: in-process, the bus has them.
        """
        names = (MANIFEST, JOURNAL, PREDICTIONS, "tracks") + ((EVENTS, PROTOCOL_LOG) if self.with_events else ())
        return tuple(_stat(self.path / name) for name in names)

    def state(self) -> dict[str, Any]:
        """The folder's part of the page state (see docs/live.md for the fields)."""
        with self._lock:
            signature = self.signature()
            if signature[:4] != self._cache.signature[:4] or not self._cache.state:
                self._cache.state = self._read() or self._cache.state
            self._cache.signature = signature
            state = dict(self._cache.state)
            journal_log = state.pop("journal_log", [])
            if not self.with_events:
                return state
            self._follow_events()
            if self._events.log:  # a session written before events.jsonl existed has only its journal to show
                state.update(self._events.bench, log=list(self._events.log)[-LOG_LINES:],
                             prompt=self._events.prompt)
            else:
                state.update(log=journal_log[-LOG_LINES:], output_on=self.output_state())
        return state

    def _follow_events(self) -> None:
        """Apply the lines appended to events.jsonl since the last call (a line still being written waits)."""
        path = self.path / EVENTS
        try:
            size = path.stat().st_size
            if size < self._events_offset:  # replaced: start over
                self._events, self._events_offset = RunView(), 0
            with open(path, "rb") as handle:
                handle.seek(self._events_offset)
                chunk = handle.read(size - self._events_offset)
        except OSError:
            return
        complete = chunk[:chunk.rfind(b"\n") + 1]
        self._events_offset += len(complete)
        for line in complete.decode("utf-8", errors="replace").splitlines():
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                self._events.apply(event)

    def _read(self) -> dict[str, Any] | None:
        try:
            manifest = self.session.manifest
            records = self.session.steps()
        except (SessionError, OSError):  # being replaced, or the folder went away: keep what we had
            return None
        summaries = self._summaries()
        return {
            "session": manifest.session_id,
            "status": manifest.status,
            "status_detail": manifest.status_detail,
            "robot": manifest.robot_name,
            "bench": manifest.bench.name,
            "plan": _plan(manifest),
            "done": len(records),
            "total": manifest.plan.n_steps,
            "eta_s": _eta_s(manifest, records),
            "points": _points(records, summaries),
            "latest": _latest(records, summaries),
            "journal_log": _journal_log(manifest, records),
            **_last_drive(records),
            **self._model(manifest),
        }

    # ---- pieces read from files -------------------------------------------------------------
    def _summaries(self) -> dict[str, dict[str, Any]]:
        """Per-step tracking summaries, each file re-read only when it changed."""
        cache = self._cache.summaries
        seen = {}
        for file in (self.path / "tracks").glob("*.json"):
            try:
                mtime = file.stat().st_mtime_ns
                if file.stem not in cache or cache[file.stem][0] != mtime:
                    cache[file.stem] = (mtime, decode_nonfinite(json.loads(file.read_text(encoding="utf-8"))))
            except (OSError, ValueError):
                continue
            seen[file.stem] = cache[file.stem][1]
        return seen

    def output_state(self) -> bool | None:
        """The generator's output as its protocol log last showed it: True on, False OFF read back, None unknown."""
        return output_from_protocol(self._log_tail())

    def _log_tail(self) -> str:
        path = self.path / PROTOCOL_LOG
        try:
            with open(path, "rb") as handle:
                handle.seek(max(0, path.stat().st_size - 256 * 1024))
                return handle.read().decode("utf-8", errors="replace")
        except OSError:
            return ""

    def _model(self, manifest: SessionManifest) -> dict[str, Any]:
        """The model's curve (fine grid), its resonances and forward/backward regions; computed once."""
        if self._cache.model is not None and self._cache.model["model"]["freq_hz"]:
            return self._cache.model
        table = self.session.predictions()
        fine = table[table["grid"] == "fine"] if "grid" in table else table
        fine = fine.sort_values("freq_hz")
        freqs = [float(f) for f in fine["freq_hz"]]
        speeds = [float(v) for v in fine["speed_mm_s"]]
        self._cache.model = {
            "model": {"freq_hz": freqs, "speed_mm_s": speeds},
            "regions": regions(freqs, speeds),
            "resonances_hz": _resonances(manifest, freqs),
        }
        return self._cache.model


def output_from_protocol(text: str) -> bool | None:
    """The output state after the last `OUTP ON`/`OUTP OFF` in a protocol log: ON once sent, OFF only when an
    `OUTP?` afterwards read back 0; None when no switch is logged or OFF was sent but not confirmed."""
    sent = list(_SWITCH.finditer(text))
    if not sent:
        return None
    if sent[-1]["state"] == "ON":
        return True
    reply = _READBACK.search(text, sent[-1].end())
    return False if reply is not None and reply["value"] in ("0", "OFF") else None


def _stat(path: Path) -> tuple[int, int] | None:
    try:
        stat = path.stat()
    except FileNotFoundError:
        return None
    return stat.st_mtime_ns, stat.st_size


def regions(freqs: list[float], speeds: list[float]) -> list[dict[str, Any]]:
    """The model's forward and backward bands as frequency spans, by the rule the report and `sessions show` use
    (`analysis.compare.regions.detect_regions`: a direction is named only where the speed has that sign, clears
    the absolute floor and reaches a fraction of that direction's peak), so the page never paints a band the
    report would not name."""
    import numpy as np

    from labrig.analysis.compare import curve_from_model, detect_regions

    finite = [(f, v) for f, v in zip(freqs, speeds) if math.isfinite(f) and math.isfinite(v)]
    if not finite:
        return []
    found = detect_regions(curve_from_model(np.array([f for f, _ in finite]), np.array([v for _, v in finite])))
    spans = [{"direction": region.direction, "from_hz": region.lo_hz, "to_hz": region.hi_hz}
             for region in (found.forward, found.backward) if region is not None]
    return sorted(spans, key=lambda span: span["from_hz"])


def _resonances(manifest: SessionManifest, freqs: list[float]) -> dict[str, float]:
    """The nominal model's resonances that fall inside the swept range."""
    from labrig.analysis.model import resonances
    from labrig.robot import RobotProfile

    try:
        found = resonances(RobotProfile.model_validate(manifest.robot).params).frequencies_hz()
    except (ValueError, ArithmeticError):
        return {}
    low, high = (min(freqs), max(freqs)) if freqs else (manifest.plan.start_hz, manifest.plan.stop_hz)
    names = ("f_theta", "f_y", "f_yp", "f_yn")
    return {name: found[name] for name in names if math.isfinite(found.get(name, math.nan))
            and low <= found[name] <= high}


def _journal_log(manifest: SessionManifest, records: list[StepRecord]) -> list[dict[str, str]]:
    """Events the journal and manifest record, for sessions without events.jsonl: each process that worked on
    the session, and the latest journaled steps, oldest first."""
    events = []
    for invocation in manifest.invocations:
        events.append((invocation.started_utc, "info", "run started"))
        if invocation.finished_utc is not None:
            detail = f" ({invocation.detail})" if invocation.detail else ""
            events.append((invocation.finished_utc, "info" if invocation.status == "complete" else "warning",
                           f"run ended: {invocation.status}{detail}"))
    for record in records[-LOG_LINES:]:
        off = "output OFF confirmed" if record.output_off_confirmed else "output OFF NOT confirmed"
        events.append((record.output_off_utc, "info" if record.output_off_confirmed else "error",
                       f"recorded {record.step_id} ({record.freq_hz / 1e3:g} kHz), {off}"))
    events.sort(key=lambda event: event[0])
    return [{"t": at.strftime("%H:%M:%S"), "level": level, "message": message} for at, level, message in events]


def _plan(manifest: SessionManifest) -> dict[str, Any]:
    plan = manifest.plan
    return {"start_hz": plan.start_hz, "stop_hz": plan.stop_hz, "step_hz": plan.step_hz, "volts": plan.volts,
            "repeats": plan.repeats, "order": plan.order, "settle_s": plan.settle_s, "record_s": plan.record_s}


def _points(records: list[StepRecord], summaries: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Every analysed step as a plotted point (speed None when the dot was lost)."""
    points = []
    for record in records:
        summary = summaries.get(record.step_id)
        if summary is None:
            continue
        points.append({"run": record.run, "freq_hz": record.freq_hz, "speed_mm_s": summary.get("speed_mm_s"),
                       "speed_se_mm_s": summary.get("speed_se_mm_s"), "step_id": record.step_id,
                       "direction": summary.get("direction"), "lost_reason": summary.get("lost_reason")})
    return points


def _latest(records: list[StepRecord], summaries: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The newest recorded step with its quality flags (analysed or not yet), and the newest analysed step, whose
    frame the page shows with its tracked path."""
    if not records:
        return None
    record = records[-1]
    summary = summaries.get(record.step_id)
    flags = []
    if summary is not None:
        flags = list(summary.get("warnings") or [])
        if summary.get("lost_reason"):
            flags.insert(0, f"lost: {summary['lost_reason']}")
    if not record.output_off_confirmed:
        flags.insert(0, "output OFF was not confirmed after this step")
    framed = next((r for r in reversed(records) if r.step_id in summaries), None)
    return {"step_id": record.step_id, "run": record.run, "freq_hz": record.freq_hz, "analysed": summary is not None,
            "frame_step_id": framed.step_id if framed else None,
            "frames": record.frames, "frames_found": summary.get("frames_found") if summary else None,
            "speed_mm_s": summary.get("speed_mm_s") if summary else None,
            "speed_se_mm_s": summary.get("speed_se_mm_s") if summary else None,
            "repositioned_before": record.repositioned_before, "flags": flags}


def _last_drive(records: list[StepRecord]) -> dict[str, Any]:
    """Bench state as far as the folder tells: the last step's read-back; the output is off between steps."""
    if not records:
        return {"freq_hz": None, "pzt_volts": None, "output_on": None, "run": None}
    last = records[-1]
    return {"freq_hz": last.readback_freq_hz, "pzt_volts": last.volts,
            "output_on": False if last.output_off_confirmed else None, "run": last.run}


def _eta_s(manifest: SessionManifest, records: list[StepRecord]) -> float | None:
    """Remaining steps × the median step period of this run so far (the plan's times before two steps exist)."""
    remaining = manifest.plan.n_steps - len(records)
    if manifest.status != "running" or remaining <= 0:
        return None
    starts = sorted(r.output_on_utc for r in records)
    periods = [(b - a).total_seconds() for a, b in zip(starts, starts[1:])]
    periods = [p for p in periods if 0 < p < 10 * (manifest.plan.settle_s + manifest.plan.record_s + 5)]
    per_step = statistics.median(periods) if periods else manifest.plan.settle_s + manifest.plan.record_s
    return remaining * per_step
