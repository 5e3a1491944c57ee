"""Which session a command means: a folder path, a session id under the sessions folder, or `latest`.

The one resolver every command that takes SESSION uses (and `labrig.open_session`): it tells a path that does
not exist apart from a folder that is not a labrig session (that second judgement is `Session.open`'s).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from labrig.errors import SessionError

if TYPE_CHECKING:
    from labrig.session.store import Session

MANIFEST = "session.json"
LATEST = "latest"
DEFAULT_SESSIONS_DIR = Path("sessions")
_IDS_HINT = "see labrig sessions list --sessions-dir DIR for the ids, or give a session folder or 'latest'"


def session_folders(sessions_dir: Path) -> list[Path]:
    """Session folders under `sessions_dir`, oldest first (ids start with their UTC creation time)."""
    if not sessions_dir.is_dir():
        return []
    return sorted((p.parent for p in sessions_dir.glob(f"*/{MANIFEST}")), key=lambda p: p.name)


def resolve_session(ref: str | Path | None, sessions_dir: Path | str = DEFAULT_SESSIONS_DIR) -> Path:
    """The folder of session `ref`: a folder path, a session id under `sessions_dir`, or `latest`/None (the newest).

    A name that is neither is a one-line `SessionError` saying it does not exist; a folder that exists is returned
    as it is, and `Session.open` (or `sessions check`) says whether it is a labrig session.
    """
    sessions_dir = Path(sessions_dir).expanduser()
    text = LATEST if ref is None else str(ref)
    if not text:
        raise SessionError("the session given is empty", _IDS_HINT)
    if text == LATEST:
        return latest_session(sessions_dir)
    path = Path(text).expanduser()
    if path.exists() or path.is_symlink():  # the folder the operator named (it may sit behind links)
        return _folder(path, text)
    if "/" not in text and text not in (".", ".."):
        by_id = sessions_dir / text
        if by_id.exists() or by_id.is_symlink():
            return _folder(by_id, text)
        where = _sessions_dir_state(sessions_dir)
        raise SessionError(f"no session {text!r}: neither a folder here nor a session id under {sessions_dir}{where}",
                           _IDS_HINT)
    raise SessionError(f"{text} does not exist", "check the path, or give a session id or 'latest' (labrig "
                                                 "sessions list --sessions-dir DIR shows them)")


def latest_session(sessions_dir: Path) -> Path:
    """The newest session folder under `sessions_dir`."""
    if not sessions_dir.exists():
        raise SessionError(f"the sessions folder {sessions_dir} does not exist",
                           "pass --sessions-dir DIR (the folder holding the session folders) or a session folder")
    if not sessions_dir.is_dir():
        raise SessionError(f"the sessions folder {sessions_dir} is not a folder",
                           "pass --sessions-dir DIR (the folder holding the session folders) or a session folder")
    folders = session_folders(sessions_dir)
    if not folders:
        raise SessionError(f"no sessions under {sessions_dir}",
                           "record one with labrig run-sweep, or pass --sessions-dir / a session folder")
    return folders[-1]


def open_session(ref: str | Path | None, sessions_dir: Path | str = DEFAULT_SESSIONS_DIR) -> Session:
    """The session `ref` names (folder, id or `latest`), opened: links refused, damage pointed at `sessions check`."""
    from labrig.session.store import Session

    return Session.open(resolve_session(ref, sessions_dir))


def _folder(path: Path, text: str) -> Path:
    if path.is_symlink() and not path.exists():
        raise SessionError(f"{text} does not exist (a link to a missing folder)", "check the path")
    if not path.is_dir():
        what = "a file" if path.is_file() else "not a folder (a pipe, socket or device)"
        raise SessionError(f"{text} is {what}, not a session folder",
                           "give the session's folder (the one holding session.json), its id or 'latest'")
    return path


def _sessions_dir_state(sessions_dir: Path) -> str:
    if not sessions_dir.exists():
        return " (that folder does not exist)"
    if not sessions_dir.is_dir():
        return " (that is not a folder)"
    return ""
