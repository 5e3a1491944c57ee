"""One session folder: create, open, journal steps, store per-step analyses and the derived tables."""

from __future__ import annotations

import fcntl
import io
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from labrig.atomic import append_line_durable, open_nofollow, write_text_atomic
from labrig.errors import SessionError, UnsafePath
from labrig.events import decode_nonfinite
from labrig.session import journal, paths, untrusted
from labrig.session.intact import require_intact
from labrig.session.manifest import SessionManifest, Status, StepRecord, utc_now
from labrig.session.names import JOURNAL, LOCK, MANIFEST, MANIFEST_COPY, PREDICTIONS, SPEEDS

SPEED_COLUMNS = ["run", "freq_hz", "volts", "speed_mm_s", "speed_se_mm_s", "frames", "frames_found",
                 "predicted_speed_mm_s"]
EXTRA_SPEED_COLUMNS = ["step_id", "paper_speed_mm_s", "direction", "lost_reason", "frames_rejected", "frames_masked"]
if TYPE_CHECKING:  # pandas and the tracker load only when a table is read or written, so the CLI starts fast
    import pandas as pd


#: Attempts at a free session id (`<id>`, `<id>-2`, ...) when sweeps start in the same second.
MAX_ID_ATTEMPTS = 100


class Session:
    """A session folder on disk; the journal `steps.jsonl` is the source of truth for what was recorded."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    # ---- creation and opening -------------------------------------------------------------
    @classmethod
    def create(cls, sessions_dir: Path, manifest: SessionManifest) -> Session:
        """Make the folder `<sessions_dir>/<session_id>` with its layout and first manifest.

        The folder sits directly under `sessions_dir`; if the id is taken (two sweeps started in the same
        second) the next free `<id>-2`, `<id>-3`, ... is used and written into the manifest.
        """
        sessions_dir = Path(sessions_dir)
        try:
            sessions_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"cannot create the sessions folder {sessions_dir} ({exc.strerror})",
                               "pass a writable --sessions-dir") from None
        path, manifest = cls._claim_folder(sessions_dir, manifest)
        for sub in ("videos", "tracks", "analyses"):
            (path / sub).mkdir()
        session = cls(path)
        session.save_manifest(manifest)
        os.close(open_nofollow(path / JOURNAL, os.O_WRONLY | os.O_CREAT | os.O_APPEND))
        return session

    @staticmethod
    def _claim_folder(sessions_dir: Path, manifest: SessionManifest) -> tuple[Path, SessionManifest]:
        """Create the first free `<id>[-n]` folder (mkdir is atomic, so concurrent sweeps never share one)."""
        base = manifest.session_id
        for attempt in range(1, MAX_ID_ATTEMPTS + 1):
            session_id = base if attempt == 1 else f"{base}-{attempt}"
            path = paths.child(sessions_dir, session_id, what="session id", pattern=paths.SESSION_ID, longest=128)
            try:
                path.mkdir()
            except FileExistsError:
                continue
            except OSError as exc:
                raise SessionError(f"cannot create session folder {path} ({exc.strerror})",
                                   "pass a writable --sessions-dir") from None
            return path, manifest if attempt == 1 else manifest.model_copy(update={"session_id": session_id})
        raise SessionError(f"{MAX_ID_ATTEMPTS} session folders named {base}[-n] already exist in {sessions_dir}",
                           "wait a second and retry, or pass another --sessions-dir")

    @classmethod
    def open(cls, path: Path | str) -> Session:
        """Open an existing session folder, checking that its manifest is readable."""
        session = cls(Path(path))
        try:
            is_link, is_file = (session.path / MANIFEST).is_symlink(), (session.path / MANIFEST).is_file()
        except OSError as exc:
            raise SessionError(f"cannot read the folder {session.path} ({exc.strerror})",
                               "check its permissions (ls -ld)") from None
        if is_link:
            raise UnsafePath(f"{session.path / MANIFEST} is a symbolic link",
                             "labrig never follows links inside a session; replace it by the real file")
        if not is_file and (session.path / MANIFEST).exists():  # a FIFO, socket, device or folder by that name
            raise UnsafePath(f"{session.path / MANIFEST} is not a regular file (a pipe, socket, device or folder)",
                             "restore the session's session.json from its origin")
        if not is_file:
            raise SessionError(f"{session.path} is not a labrig session (no {MANIFEST})",
                               "give a folder under sessions/ made by labrig run-sweep (see labrig sessions list)")
        session.refuse_links()
        # validates the manifest; damage points at `labrig sessions check`
        require_intact(session.path, session.manifest.status)
        return session

    def refuse_links(self) -> None:
        """Raise `UnsafePath` if the session's files or its videos/, tracks/ or analyses/ hold a symbolic link:
        labrig writes and reads those, and must never do so through a link planted in a session from elsewhere."""
        for folder in (self.path, *(self.path / sub for sub in ("videos", "tracks", "analyses"))):
            if folder != self.path and not folder.is_dir():
                continue
            try:
                entries = list(os.scandir(folder))
            except OSError as exc:
                raise SessionError(f"cannot read the folder {folder} ({exc.strerror})",
                                   "check its permissions (ls -ld)") from None
            for entry in entries:
                if entry.is_symlink():
                    raise UnsafePath(f"{entry.path} in session {self.path.name} is a symbolic link",
                                     "labrig never follows links inside a session; replace it by the real file "
                                     "or folder")

    @contextmanager
    def exclusive(self, doing: str = "resuming") -> Iterator[None]:
        """Hold the session's lock: one process records into (or analyses) a session at a time."""
        with os.fdopen(open_nofollow(self.path / LOCK, os.O_RDWR | os.O_CREAT), "r+b") as handle:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise SessionError(f"session {self.path.name} is in use by another labrig process",
                                   f"wait for it to finish (labrig sessions show) before {doing}") from None
            try:
                yield
            finally:
                fcntl.flock(handle.fileno(), fcntl.LOCK_UN)

    # ---- manifest ----------------------------------------------------------------------------
    @property
    def manifest(self) -> SessionManifest:
        try:
            data = untrusted.read_bytes(self.path / MANIFEST, max_bytes=untrusted.MANIFEST_BYTES, what="manifest")
        except OSError as exc:
            raise SessionError(f"cannot read {self.path / MANIFEST} ({exc.strerror})",
                               "check the file's permissions (ls -l) and that the folder is a labrig session") from None
        fix = (f"run labrig sessions check {self.path} --repair to restore it from {MANIFEST_COPY}"
               if (self.path / MANIFEST_COPY).exists() else
               f"restore it from your own backup (there is no {MANIFEST_COPY})")
        try:
            return SessionManifest.model_validate_json(data)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(p) for p in first["loc"])
            detail = f"field {where}: {first['msg']}" if where else first["msg"]
            raise SessionError(f"{self.path / MANIFEST} is damaged ({detail})",
                               fix + "; the raw videos and steps.jsonl are untouched") from None
        except ValueError as exc:
            raise SessionError(f"{self.path / MANIFEST} is damaged ({str(exc).splitlines()[0]})",
                               fix + "; the raw videos and steps.jsonl are untouched") from None

    def save_manifest(self, manifest: SessionManifest) -> None:
        manifest.updated_utc = utc_now()
        text = manifest.model_dump_json(indent=2)
        write_text_atomic(self.path / MANIFEST, text)
        write_text_atomic(self.path / MANIFEST_COPY, text)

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
        return journal.in_force(self.attempts())

    def attempts(self) -> list[journal.Attempt]:
        """Every readable attempt in the journal, in journal order, each marked in force, voided or shadowed."""
        path = self.journal_path
        if not path.exists() and not path.is_symlink():
            return []
        try:
            return journal.read_attempts(_journal_lines(path), str(path))
        except OSError as exc:
            raise SessionError(f"cannot read {path} ({exc.strerror})", "check the file's permissions (ls -l)") from None

    def void_step(self, record: StepRecord, reason: str) -> None:
        """Journal that this attempt of a step is not to be trusted (e.g. its video was damaged): it is redone."""
        self._repair_journal_tail()
        append_line_durable(self.journal_path, journal.void_text(record.step_id, record.attempt, reason,
                                                                 utc_now().isoformat()))

    def append_step(self, record: StepRecord) -> None:
        """Journal a recorded step durably; the step counts as done once this returns."""
        self._repair_journal_tail()
        append_line_durable(self.journal_path, record.model_dump_json())

    def _repair_journal_tail(self) -> None:
        """Terminate a line left unfinished by a crash so the next record starts on its own line."""
        path = self.journal_path
        if path.exists() and path.stat().st_size:
            with os.fdopen(open_nofollow(path, os.O_RDWR), "rb+") as handle:
                handle.seek(-1, 2)
                if handle.read(1) != b"\n":
                    handle.write(b"\n")

    # ---- raw files ---------------------------------------------------------------------------
    def video_stem(self, step_id: str) -> Path:
        """Where the next attempt of a step records: a fresh name, so no earlier file is overwritten."""
        return self.next_video(step_id)[0]

    def next_video(self, step_id: str) -> tuple[Path, int]:
        """The next attempt's stem and its attempt number (kept in the journal, never parsed back)."""
        paths.matching(paths.STEP_ID, step_id, source="the plan", field="step_id", expected="a step id")
        videos = paths.real_folder(self.path / "videos", source=self.path.name)
        attempt = 1
        while any(videos.glob(f"{step_id}.a{attempt}*")) or any(
                (videos / "damaged").glob(f"{step_id}.a{attempt}*")):
            attempt += 1
        return videos / f"{step_id}.a{attempt}", attempt

    def relative(self, path: Path) -> str:
        """`path` relative to the session folder; a recording that landed elsewhere is a SessionError."""
        try:
            return Path(path).resolve().relative_to(self.path.resolve()).as_posix()
        except ValueError:
            raise UnsafePath(f"{path} is not inside the session folder {self.path}",
                             "check that videos/ in the session is a real folder, not a link") from None

    def video_path(self, record: StepRecord) -> Path:
        """The video a journal line names, checked to be that step's file under videos/ (no link followed, at any
        depth; a regular, non-sparse file or a folder of them, see `untrusted.check_video`)."""
        path = paths.video_file(self.path, record.video, record.step_id, source=str(self.journal_path))
        untrusted.check_video(self.path, path)
        return path

    def tracks_dir(self, root: Path | None = None) -> Path:
        """`root/tracks/` (the live analysis's by default), a real folder inside the session."""
        root = self.path if root is None else root
        return paths.real_folder(root / "tracks", source=self.path.name)

    # ---- analyses ----------------------------------------------------------------------------
    def analysis_root(self, name: str | None = None) -> Path:
        """The live analysis lives in the session folder; named re-analyses under `analyses/<name>/`."""
        if name is None:
            return self.path
        analyses = paths.real_folder(self.path / "analyses", source=self.path.name)
        return paths.child(analyses, name, what="analysis name")

    def write_step_analysis(self, root: Path, step_id: str, track: pd.DataFrame, summary: dict[str, Any]) -> None:
        """Store one step's trajectory and summary under `root/tracks/`, atomically."""
        from labrig.analysis.tracking.files import write_step_files

        tracks = self.tracks_dir(root)
        for suffix in (".csv", ".json"):  # the step id is checked before anything is written
            paths.step_file(tracks.parent, "tracks", step_id, suffix, source="the step to store")
        write_step_files(tracks, step_id, track, summary)

    def step_summaries(self, root: Path) -> dict[str, dict[str, Any]]:
        """Per-step tracking summaries found under `root/tracks/`."""
        out: dict[str, dict[str, Any]] = {}
        tracks = root / "tracks"
        if tracks.is_symlink():
            raise UnsafePath(f"{tracks} is a symbolic link", "labrig never follows links inside a session")
        for file in sorted(tracks.glob("*.json")):
            if not paths.STEP_ID.fullmatch(file.stem):
                continue
            try:
                summary = decode_nonfinite(json.loads(untrusted.read_bytes(
                    file, max_bytes=untrusted.SUMMARY_BYTES, root=self.path, what="tracking summary")))
            except (OSError, ValueError, RecursionError, UnsafePath):
                continue  # unreadable, too deep, too large, a FIFO or a link: the step counts as not analysed
            if isinstance(summary, dict):
                out[file.stem] = summary
        return out

    def read_track(self, root: Path, step_id: str) -> bytes | None:
        """A step's trajectory CSV under `root/tracks/` as bytes, or None when missing or unreadable."""
        try:
            return untrusted.read_bytes(paths.step_file(root, "tracks", step_id, ".csv", source="the journal"),
                                        max_bytes=untrusted.TABLE_BYTES, root=self.path, what="trajectory")
        except (OSError, UnsafePath):
            return None

    def rebuild_speeds(self, root: Path | None = None) -> pd.DataFrame:
        """Derive `speeds.csv` under `root` from the journal, the per-step summaries and the predictions."""
        import pandas as pd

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
                "frames_rejected": summary.get("frames_rejected"), "frames_masked": summary.get("frames_masked"),
            })
        table = pd.DataFrame(rows, columns=SPEED_COLUMNS + EXTRA_SPEED_COLUMNS)
        table = table.sort_values(["run", "freq_hz"], kind="stable").reset_index(drop=True)
        write_text_atomic(root / SPEEDS, table.to_csv(index=False))
        return table

    # ---- derived tables ----------------------------------------------------------------------
    def write_predictions(self, table: pd.DataFrame) -> None:
        write_text_atomic(self.path / PREDICTIONS, table.to_csv(index=False))

    def predictions(self) -> pd.DataFrame:
        import pandas as pd

        path = self.path / PREDICTIONS
        if not path.exists() and not path.is_symlink():
            return pd.DataFrame(columns=["freq_hz", "speed_mm_s", "grid"])
        return _read_table(path, "predictions")

    def predicted_by_frequency(self) -> dict[float, float]:
        table = self.predictions()
        plan_rows = table[table["grid"] == "plan"] if "grid" in table else table
        pairs = zip(plan_rows["freq_hz"], plan_rows["speed_mm_s"], strict=True)
        return {round(float(f), 3): float(v) for f, v in pairs}

    def speeds(self, name: str | None = None) -> pd.DataFrame:
        """The measured speeds of the live analysis, or of the named re-analysis."""
        import pandas as pd

        path = self.analysis_root(name) / SPEEDS
        if not path.exists() and not path.is_symlink():
            return pd.DataFrame(columns=SPEED_COLUMNS + EXTRA_SPEED_COLUMNS)
        return _read_table(path, "speeds")


def _journal_lines(path: Path) -> Iterator[tuple[int, str]]:
    """The journal's `(line number, text)` pairs through the one reader: a regular file, streamed, each line at
    most `untrusted.LINE_BYTES` (a longer one is an error naming it, and is never held in memory)."""
    for line in untrusted.read_lines(path, what="journal"):
        if line.text is None:
            raise UnsafePath(f"{path} line {line.number} is {line.length:,} bytes long, more than the "
                             f"{untrusted.LINE_BYTES:,} a step record can be", paths.JOURNAL_FIX)
        yield line.number, line.text


def _read_table(path: Path, what: str) -> pd.DataFrame:
    """A derived CSV of the session; a damaged one is a one-line error (it can be rebuilt from the journal)."""
    import pandas as pd

    try:
        return pd.read_csv(io.BytesIO(untrusted.read_bytes(path, max_bytes=untrusted.TABLE_BYTES, what="table")))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError) as exc:
        raise SessionError(f"{path} is damaged ({type(exc).__name__})",
                           f"run labrig sessions check {path.parent} --repair to rebuild the {what} table") from None


@dataclass(frozen=True)
class Listed:
    """One folder found by `list_sessions`: the open session, or why it could not be read."""

    folder: Path
    session: Session | None
    problem: str | None = None


def list_sessions(sessions_dir: Path) -> list[Listed]:
    """Every folder directly under `sessions_dir` holding a manifest, sorted; an unreadable one (damaged,
    no permission, a link) is listed with its problem instead of stopping the listing."""
    sessions_dir = Path(sessions_dir)
    try:
        folders = sorted(p for p in sessions_dir.iterdir() if _has_manifest(p))
    except OSError:
        return []
    listed = []
    for folder in folders:
        try:
            listed.append(Listed(folder, Session.open(folder)))
        except SessionError as exc:
            listed.append(Listed(folder, None, exc.problem))
        except OSError as exc:
            listed.append(Listed(folder, None, f"cannot read it ({exc.strerror})"))
    return listed


def _has_manifest(folder: Path) -> bool:
    """True if `folder` holds a `session.json` (or cannot be looked into, so it is listed as unreadable)."""
    try:
        return folder.is_dir() and ((folder / MANIFEST).exists() or (folder / MANIFEST).is_symlink())
    except PermissionError:
        return True
