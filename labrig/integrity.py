"""What makes a session trustworthy: recordings verified before they are journaled, journal lines that match the
plan, a hash of plan + bench that resume checks, and damaged recordings set aside (never deleted)."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
from pathlib import Path

from labrig.bench_file import BenchConfig
from labrig.drivers.camera.base import Recording, frame_count
from labrig.drivers.camera.writer import sha256_file, sha256_listing
from labrig.errors import LabrigError, SessionError, UnsafePath
from labrig.plan import SweepPlan
from labrig.session.manifest import StepRecord

log = logging.getLogger(__name__)
DAMAGED_DIR = "damaged"
#: A recording may be this many frames short or long of the plan (vendor software rounds its own lengths).
FRAME_SLACK = 1
#: A paced camera on a busy PC may spread its frames over longer than planned; beyond this factor the
#: frame timing is not what the plan meant and the step is refused.
MAX_DURATION_FACTOR = 10.0


class DamagedRecording(LabrigError):
    """A recording does not hold what the plan asked for (short, wrong size, or its bytes changed)."""


def plan_hash(plan: SweepPlan, bench: BenchConfig) -> str:
    """SHA-256 of the plan and the bench as stored in session.json, so resume can tell they were not edited."""
    canonical = json.dumps({"plan": plan.model_dump(mode="json"), "bench": bench.model_dump(mode="json")},
                           sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def recording_sha256(path: Path) -> str:
    """The checksum a camera stores for `path` (see `Recording.sha256`): a file's bytes, or the listing of an
    image folder or of a Photron header + .mraw pair."""
    if path.is_dir():
        return sha256_listing({p.relative_to(path).as_posix(): p for p in sorted(path.rglob("*")) if p.is_file()})
    if path.suffix.lower() in (".cih", ".cihx"):
        mraw = path.with_suffix(".mraw")
        return sha256_listing({path.name: path, mraw.name: mraw})
    return sha256_file(path)


def avi_frames(path: Path) -> int | None:
    """Frames actually present in an AVI file: video chunks of the `movi` list that lie wholly inside the file
    (a writer that hit a full disk leaves the header's count but not the frames). None if not a RIFF AVI."""
    size = path.stat().st_size
    with open(path, "rb") as handle:
        head = handle.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"AVI ":
            return None
        offset, frames = 12, 0
        while offset + 8 <= size:
            handle.seek(offset)
            fourcc, length = struct.unpack("<4sI", handle.read(8))
            if fourcc == b"LIST":
                kind = handle.read(4)
                offset += 12 if kind == b"movi" else 8 + length + (length & 1)
                continue
            if offset + 8 + length > size:
                break
            if fourcc[2:] in (b"dc", b"db") and length > 0:
                frames += 1
            offset += 8 + length + (length & 1)
        return frames


def frames_in_file(path: Path) -> int | None:
    """Frames the file itself holds (None where the format gives no cheap count)."""
    if path.is_file() and path.suffix.lower() == ".avi":
        return avi_frames(path)
    if path.is_file() and path.suffix.lower() == ".mkv":
        import cv2

        capture = cv2.VideoCapture(str(path))
        count = 0
        while capture.grab():
            count += 1
        capture.release()
        return count
    return None


def verify_recording(recording: Recording, plan: SweepPlan, width: int, height: int, fps: float) -> None:
    """Raise `DamagedRecording` unless frame count, frame size, duration and checksum are as planned."""
    name = recording.path.name
    expected = frame_count(plan.record_s, fps)
    problems = []
    if abs(recording.frames - expected) > FRAME_SLACK:
        problems.append(f"{recording.frames} frames instead of {expected}")
    if (recording.width, recording.height) != (width, height):
        problems.append(f"{recording.width}x{recording.height} px instead of {width}x{height}")
    too_short = recording.duration_s < plan.record_s - (FRAME_SLACK + 0.5) / fps
    if too_short or recording.duration_s > MAX_DURATION_FACTOR * plan.record_s + FRAME_SLACK / fps:
        problems.append(f"{recording.duration_s:.3f} s long instead of {plan.record_s:g} s")
    if not problems:
        try:
            in_file = frames_in_file(recording.path)
            if in_file is not None and in_file != recording.frames:
                problems.append(f"the file holds {in_file} of its {recording.frames} frames")
            elif recording_sha256(recording.path) != recording.sha256:
                problems.append("its bytes do not match the checksum the camera gave")
        except OSError as exc:
            problems.append(f"it cannot be read back ({exc.strerror})")
    if problems:
        raise DamagedRecording(f"the recording {name} is damaged: {'; '.join(problems)}; the step is not kept",
                               "check free disk space and the camera, then labrig resume SESSION redoes the step")


def check_record(session_path: Path, record: StepRecord) -> str | None:
    """Why a journaled step's video cannot be trusted (missing, or checksum mismatch), or None if it is fine."""
    from labrig.session import untrusted

    path = session_path / record.video
    if not path.exists() and not path.is_symlink():
        return "its video is missing"
    try:
        untrusted.check_video(session_path, path)
        if recording_sha256(path) != record.video_sha256:
            return "its video does not match the journaled checksum"
    except UnsafePath as exc:
        return f"its video is not usable ({exc.problem})"
    except OSError as exc:
        return f"its video cannot be read ({exc.strerror})"
    return None


def set_aside(session_path: Path, record: StepRecord) -> Path | None:
    """Move a damaged video (and its timestamps) under `videos/damaged/`; never deletes anything."""
    source = session_path / record.video
    if not source.exists():
        return None
    target_dir = session_path / "videos" / DAMAGED_DIR
    target_dir.mkdir(parents=True, exist_ok=True)
    target = target_dir / source.name
    n = 1
    while target.exists():
        n += 1
        target = target_dir / f"{source.name}.{n}"
    os.replace(source, target)
    for sidecar in source.parent.glob(source.name.split(".")[0] + f".a{record.attempt}*"):
        if sidecar.is_file():
            os.replace(sidecar, target_dir / sidecar.name)
    log.warning("step %s: %s moved aside to %s", record.step_id, source.name, target)
    return target


def check_journal(records: list[StepRecord], plan: SweepPlan) -> None:
    """Every journal line must be a step of the plan with the plan's run, frequency and voltage."""
    planned = {step.step_id: step for step in plan.steps()}
    for record in records:
        step = planned.get(record.step_id)
        if step is None:
            raise SessionError(f"steps.jsonl holds step {record.step_id}, which is not in the session's plan",
                               "remove that line (keep a copy); the journal must only hold planned steps")
        if (record.run, record.freq_hz, record.volts) != (step.run, step.freq_hz, step.volts):
            raise SessionError(
                f"steps.jsonl step {record.step_id} says run {record.run}, {record.freq_hz:g} Hz, {record.volts:g} V "
                f"but the plan has run {step.run}, {step.freq_hz:g} Hz, {step.volts:g} V",
                "restore the session's steps.jsonl and session.json from a backup")


def verify_hash(stored: str | None, plan: SweepPlan, bench: BenchConfig, where: Path) -> None:
    """Refuse a session whose plan or bench was edited after the sweep started."""
    if stored is None:
        log.warning("%s has no plan hash (made by an older labrig); its plan cannot be verified", where)
        return
    if plan_hash(plan, bench) != stored:
        raise SessionError(f"{where}: the plan or bench in session.json was changed after the sweep started "
                           "(its hash does not match)",
                           "restore session.json from a backup, or start a new sweep with the new settings")
