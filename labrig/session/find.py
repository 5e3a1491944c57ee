"""Which session a command means: a folder path, a session id under the sessions folder, or `latest`."""

from __future__ import annotations

from pathlib import Path

from labrig.errors import SessionError

MANIFEST = "session.json"
LATEST = "latest"
DEFAULT_SESSIONS_DIR = Path("sessions")


def session_folders(sessions_dir: Path) -> list[Path]:
    """Session folders under `sessions_dir`, oldest first (ids start with their UTC creation time)."""
    if not sessions_dir.is_dir():
        return []
    return sorted((p.parent for p in sessions_dir.glob(f"*/{MANIFEST}")), key=lambda p: p.name)


def resolve_session(ref: str | Path | None, sessions_dir: Path = DEFAULT_SESSIONS_DIR) -> Path:
    """The folder of session `ref` (path, id, or `latest`/None for the newest under `sessions_dir`)."""
    text = LATEST if ref is None else str(ref)
    if text == LATEST:
        folders = session_folders(sessions_dir)
        if not folders:
            raise SessionError(f"no sessions under {sessions_dir}",
                               "record one with labrig run-sweep, or pass --sessions-dir / a session folder")
        return folders[-1]
    path = Path(text).expanduser()
    if path.is_dir():
        return path
    by_id = sessions_dir / text
    if by_id.is_dir():
        return by_id
    raise SessionError(f"no session {text!r}: neither a folder nor a session id under {sessions_dir}",
                       "see labrig sessions list for the ids, or give a session folder or 'latest'")
