"""One session folder: create, open, journal steps, store per-step analyses and the derived tables."""

from __future__ import annotations

import fcntl
import json
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pandas as pd
from pydantic import ValidationError

from labrig.analysis.tracking.pipeline import format_track_csv
from labrig.atomic import append_line_durable, write_text_atomic
from labrig.errors import SessionError
from labrig.events import decode_nonfinite, dumps_safe
from labrig.session.manifest import SessionManifest, Status, StepRecord, utc_now

MANIFEST = "session.json"
LOCK = ".lock"
JOURNAL = "steps.jsonl"
SPEEDS = "speeds.csv"
PREDICTIONS = "predictions.csv"
SPEED_COLUMNS = ["run", "freq_hz", "volts", "speed_mm_s", "speed_se_mm_s", "frames", "frames_found",
                 "predicted_speed_mm_s"]
EXTRA_SPEED_COLUMNS = ["step_id", "paper_speed_mm_s", "direction", "lost_reason"]
_ANALYSIS_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class Session:
    """A session folder on disk; the journal `steps.jsonl` is the source of truth for what was recorded."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    # ---- creation and opening -------------------------------------------------------------
    @classmethod
    def create(cls, sessions_dir: Path, manifest: SessionManifest) -> Session:
        """Make the folder `<sessions_dir>/<session_id>` with its layout and first manifest."""
        path = Path(sessions_dir) / manifest.session_id
        try:
            path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            raise SessionError(f"session folder {path} already exists",
                               "wait a second and retry, or pass another --sessions-dir") from None
        except OSError as exc:
            raise SessionError(f"cannot create session folder {path} ({exc.strerror})",
                               "pass a writable --sessions-dir") from None
        for sub in ("videos", "tracks", "analyses"):
            (path / sub).mkdir()
        session = cls(path)
        session.save_manifest(manifest)
        (path / JOURNAL).touch()
        return session

    @classmethod
    def open(cls, path: Path | str) -> Session:
        """Open an existing session folder, checking that its manifest is readable."""
        session = cls(Path(path))
        if not (session.path / MANIFEST).is_file():
            raise SessionError(f"{session.path} is not a labrig session (no {MANIFEST})",
                               "give a folder under sessions/ made by labrig run-sweep (see labrig sessions list)")
        session.manifest  # noqa: B018 - validates
        return session

    @contextmanager
    def exclusive(self) -> Iterator[None]:
        """Hold the session's lock: one process records into a session at a time."""
        with open(self.path / LOCK, "a+b") as handle:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise SessionError(f"session {self.path.name} is in use by another labrig process",
                                   "wait for it to finish (labrig sessions show) before resuming") from None
            try:
                yield
            finally:
                fcntl.flock(handle.fileno(), fcntl.LOCK_UN)

    # ---- manifest ----------------------------------------------------------------------------
    @property
    def manifest(self) -> SessionManifest:
        try:
            return SessionManifest.model_validate_json((self.path / MANIFEST).read_text(encoding="utf-8"))
        except (ValidationError, ValueError) as exc:
            raise SessionError(f"{self.path / MANIFEST} is damaged ({str(exc).splitlines()[0]})",
                               "restore it from a backup; the raw videos and steps.jsonl are untouched") from None

    def save_manifest(self, manifest: SessionManifest) -> None:
        manifest.updated_utc = utc_now()
        write_text_atomic(self.path / MANIFEST, manifest.model_dump_json(indent=2))

    def set_status(self, status: Status, detail: str | None = None) -> SessionManifest:
        """Record the session's status (and close the current invocation with it)."""
        manifest = self.manifest
        manifest.status = status
        manifest.status_detail = detail
        if manifest.invocations and manifest.invocations[-1].finished_utc is None:
            manifest.invocations[-1].status = status
            manifest.invocations[-1].detail = detail
            if status != "running":
                manifest.invocations[-1].finished_utc = utc_now()
        self.save_manifest(manifest)
        return manifest

    # ---- journal -----------------------------------------------------------------------------
    @property
    def journal_path(self) -> Path:
        return self.path / JOURNAL

    def steps(self) -> list[StepRecord]:
        """Every complete journal line not voided later; a line cut short by a crash is skipped (its step is
        redone). A void line (`{"void": step_id, "attempt": n, ...}`, see `void_step`) drops that attempt."""
        if not self.journal_path.exists():
            return []
        records: dict[str, StepRecord] = {}
        voided: set[tuple[str, int]] = set()
        for line in self.journal_path.read_text(encoding="utf-8", errors="replace").splitlines():
            if not line.strip():
                continue
            if line.startswith('{"void"'):
                void = _void_line(line)
                if void is not None:
                    voided.add(void)
                    if void[0] in records and records[void[0]].attempt == void[1]:
                        del records[void[0]]
                continue
            try:
                record = StepRecord.model_validate_json(line)
            except (ValidationError, ValueError):
                continue
            if (record.step_id, record.attempt) not in voided:
                records.setdefault(record.step_id, record)
        return list(records.values())

    def void_step(self, record: StepRecord, reason: str) -> None:
        """Journal that this attempt of a step is not to be trusted (e.g. its video was damaged): it is redone."""
        self._repair_journal_tail()
        append_line_durable(self.journal_path, json.dumps({"void": record.step_id, "attempt": record.attempt,
                                                           "reason": reason, "utc": utc_now().isoformat()}))

    def append_step(self, record: StepRecord) -> None:
        """Journal a recorded step durably; the step counts as done once this returns."""
        self._repair_journal_tail()
        append_line_durable(self.journal_path, record.model_dump_json())

    def _repair_journal_tail(self) -> None:
        """Terminate a line left unfinished by a crash so the next record starts on its own line."""
        path = self.journal_path
        if path.exists() and path.stat().st_size:
            with open(path, "rb+") as handle:
                handle.seek(-1, 2)
                if handle.read(1) != b"\n":
                    handle.write(b"\n")

    # ---- raw files ---------------------------------------------------------------------------
    def video_stem(self, step_id: str) -> Path:
        """Where the next attempt of a step records: a fresh name, so no earlier file is overwritten."""
        return self.next_video(step_id)[0]

    def next_video(self, step_id: str) -> tuple[Path, int]:
        """The next attempt's stem and its attempt number (kept in the journal, never parsed back)."""
        videos = self.path / "videos"
        attempt = 1
        while any(videos.glob(f"{step_id}.a{attempt}*")) or any(
                (videos / "damaged").glob(f"{step_id}.a{attempt}*")):
            attempt += 1
        return videos / f"{step_id}.a{attempt}", attempt

    def relative(self, path: Path) -> str:
        return Path(path).resolve().relative_to(self.path.resolve()).as_posix()

    # ---- analyses ----------------------------------------------------------------------------
    def analysis_root(self, name: str | None = None) -> Path:
        """The live analysis lives in the session folder; named re-analyses under `analyses/<name>/`."""
        if name is None:
            return self.path
        if not _ANALYSIS_NAME.fullmatch(name):
            raise SessionError(f"analysis name {name!r} is not usable as a folder name",
                               "use letters, digits, '.', '_' or '-' (at most 64 characters)")
        return self.path / "analyses" / name

    def write_step_analysis(self, root: Path, step_id: str, track: pd.DataFrame, summary: dict[str, Any]) -> None:
        """Store one step's trajectory and summary under `root/tracks/`, atomically."""
        tracks = root / "tracks"
        tracks.mkdir(parents=True, exist_ok=True)
        write_text_atomic(tracks / f"{step_id}.csv", format_track_csv(track))
        write_text_atomic(tracks / f"{step_id}.json", dumps_safe(summary, indent=2))

    def step_summaries(self, root: Path) -> dict[str, dict[str, Any]]:
        """Per-step tracking summaries found under `root/tracks/`."""
        out: dict[str, dict[str, Any]] = {}
        for file in sorted((root / "tracks").glob("*.json")):
            try:
                out[file.stem] = decode_nonfinite(json.loads(file.read_text(encoding="utf-8")))
            except (OSError, ValueError):
                continue
        return out

    def rebuild_speeds(self, root: Path | None = None) -> pd.DataFrame:
        """Derive `speeds.csv` under `root` from the journal, the per-step summaries and the predictions."""
        root = self.path if root is None else root
        summaries = self.step_summaries(root)
        predicted = self.predicted_by_frequency()
        rows = []
        for record in self.steps():
            summary = summaries.get(record.step_id)
            if summary is None:
                continue
            rows.append({
                "run": record.run, "freq_hz": record.freq_hz, "volts": record.volts,
                "speed_mm_s": summary.get("speed_mm_s"), "speed_se_mm_s": summary.get("speed_se_mm_s"),
                "frames": summary.get("frames"), "frames_found": summary.get("frames_found"),
                "predicted_speed_mm_s": predicted.get(round(record.freq_hz, 3)),
                "step_id": record.step_id, "paper_speed_mm_s": summary.get("paper_speed_mm_s"),
                "direction": summary.get("direction"), "lost_reason": summary.get("lost_reason"),
            })
        table = pd.DataFrame(rows, columns=SPEED_COLUMNS + EXTRA_SPEED_COLUMNS)
        table = table.sort_values(["run", "freq_hz"], kind="stable").reset_index(drop=True)
        write_text_atomic(root / SPEEDS, table.to_csv(index=False))
        return table

    # ---- derived tables ----------------------------------------------------------------------
    def write_predictions(self, table: pd.DataFrame) -> None:
        write_text_atomic(self.path / PREDICTIONS, table.to_csv(index=False))

    def predictions(self) -> pd.DataFrame:
        path = self.path / PREDICTIONS
        if not path.exists():
            return pd.DataFrame(columns=["freq_hz", "speed_mm_s", "grid"])
        return _read_table(path, "predictions")

    def predicted_by_frequency(self) -> dict[float, float]:
        table = self.predictions()
        plan_rows = table[table["grid"] == "plan"] if "grid" in table else table
        return {round(float(f), 3): float(v) for f, v in zip(plan_rows["freq_hz"], plan_rows["speed_mm_s"])}

    def speeds(self, name: str | None = None) -> pd.DataFrame:
        """The measured speeds of the live analysis, or of the named re-analysis."""
        path = self.analysis_root(name) / SPEEDS
        if not path.exists():
            return pd.DataFrame(columns=SPEED_COLUMNS + EXTRA_SPEED_COLUMNS)
        return _read_table(path, "speeds")


def _void_line(line: str) -> tuple[str, int] | None:
    try:
        data = json.loads(line)
        return str(data["void"]), int(data["attempt"])
    except (ValueError, KeyError, TypeError):
        return None


def _read_table(path: Path, what: str) -> pd.DataFrame:
    """A derived CSV of the session; a damaged one is a one-line error (it can be rebuilt from the journal)."""
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise SessionError(f"{path} is damaged ({type(exc).__name__})",
                           f"delete it; labrig resume or labrig analyze rebuilds the {what} table") from None
