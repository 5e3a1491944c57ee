"""The one place that turns a path read from a session, or a name given by a user, into a path inside it.

Session folders come from elsewhere (mailed, copied, on shared storage), so every name they hold is
untrusted: it must be relative, normalised (no `.`, `..` or empty parts, no backslash or NUL), match the
strict pattern of what it names, and no symbolic link inside the session is ever followed. A violation
is an `UnsafePath`, one line naming the file and the field it came from.
"""

from __future__ import annotations

import re
from pathlib import Path

from labrig.errors import UnsafePath

#: A step id as `labrig.plan.step_id` makes it: repeat number and frequency to the millihertz.
STEP_ID = re.compile(r"r\d{2,4}_\d{7,10}Hz(?:\d{3})?")
#: A recorded video as the cameras name it: `videos/<step id>[.a<attempt>]<one or more suffixes>`.
VIDEO = re.compile(rf"videos/(?P<step_id>{STEP_ID.pattern})(?:\.[A-Za-z0-9]{{1,12}}){{1,4}}")
#: What to do about a journal line that breaks these rules.
JOURNAL_FIX = "the journal was edited or made elsewhere; remove that line or restore it from the session's origin"
#: The pydantic error type of a name that fails these rules inside a model (see `manifest.StepRecord`).
UNSAFE_ERROR = "unsafe_path"
#: A folder or file name a user picks (analysis names): no leading dot, no separators.
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
#: A session id: the name of a folder directly under the sessions dir.
SESSION_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def relative_parts(text: str, *, source: str, field: str) -> tuple[str, ...]:
    """The parts of a relative, normalised POSIX path, or `UnsafePath` naming `source` and `field`."""
    shown = f"{source}: {field} {text!r}"
    if not isinstance(text, str) or not text:
        raise UnsafePath(f"{shown} is empty", "restore the file from the session's origin")
    if "\x00" in text or "\\" in text:
        raise UnsafePath(f"{shown} holds a NUL or backslash", "a session path is relative, with '/' separators")
    if text.startswith("/"):
        raise UnsafePath(f"{shown} is an absolute path", "a session path is relative to the session folder")
    parts = tuple(text.split("/"))
    if any(part in ("", ".", "..") for part in parts):
        raise UnsafePath(f"{shown} is not a normalised relative path (empty, '.' or '..' part)",
                         "a session path may not leave the session folder")
    return parts


def inside(root: Path, relative: str, *, source: str, field: str) -> Path:
    """`root/relative` after checking the name and that no part of it below `root` is a symbolic link.

    `root` itself (the session folder the operator named) may sit behind links; nothing inside it may.
    """
    current = Path(root)
    for part in relative_parts(relative, source=source, field=field):
        current = current / part
        if current.is_symlink():
            raise UnsafePath(f"{source}: {field} {relative!r} goes through the symbolic link {current}",
                             "labrig never follows links inside a session; replace the link by the real file")
    if not current.resolve().is_relative_to(Path(root).resolve()):  # belt and braces: `root` moved under us
        raise UnsafePath(f"{source}: {field} {relative!r} leads outside {root}", "restore the session folder")
    return current


def matching(pattern: re.Pattern[str], value: str, *, source: str, field: str, expected: str) -> str:
    """`value` if it matches `pattern` in full, else `UnsafePath` naming the file and the field."""
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise UnsafePath(f"{source}: {field} {value!r} is not {expected}",
                         "the file was edited or made elsewhere; restore it from the session's origin")
    return value


def step_file(root: Path, folder: str, step_id: str, suffix: str, *, source: str) -> Path:
    """`root/<folder>/<step_id><suffix>` (e.g. tracks/r01_0010000Hz.json) with a checked step id."""
    matching(STEP_ID, step_id, source=source, field="step_id", expected="a step id such as r01_0010000Hz")
    return inside(root, f"{folder}/{step_id}{suffix}", source=source, field="step_id")


def video_file(session_root: Path, video: str, step_id: str, *, source: str) -> Path:
    """The recorded video a journal line names: `videos/<its own step id>...`, inside the session."""
    match = VIDEO.fullmatch(video) if isinstance(video, str) else None
    if match is None or match["step_id"] != step_id:
        raise UnsafePath(f"{source}: video {video!r} is not a video of step {step_id!r} under videos/",
                         JOURNAL_FIX)
    return inside(session_root, video, source=source, field="video")


def child(parent: Path, name: str, *, what: str, pattern: re.Pattern[str] = NAME, longest: int = 64) -> Path:
    """`parent/name` for a name given by a user (analysis name, session id): one plain part, no link."""
    if not isinstance(name, str) or not pattern.fullmatch(name):
        raise UnsafePath(f"{what} {name!r} is not usable as a folder name",
                         f"use letters, digits, '.', '_' or '-', starting with a letter or digit (at most {longest})")
    path = Path(parent) / name
    if path.is_symlink():
        raise UnsafePath(f"{what} {name!r}: {path} is a symbolic link", "labrig never follows links there")
    return path


def real_folder(path: Path, *, source: str) -> Path:
    """`path` if it is a real folder (not a link); made if missing. For videos/, tracks/, analyses/."""
    if path.is_symlink():
        raise UnsafePath(f"{source}: {path} is a symbolic link",
                         "labrig never follows links inside a session; replace the link by a real folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


__all__ = ["JOURNAL_FIX", "NAME", "SESSION_ID", "STEP_ID", "UNSAFE_ERROR", "VIDEO", "UnsafePath", "child", "inside",
           "matching", "real_folder", "relative_parts", "step_file", "video_file"]
