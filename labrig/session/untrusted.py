"""The one reader for files that come from a session (or any folder handed over from elsewhere).

A session folder is untrusted data: a "file" in it may be a FIFO (an `open` that never returns), a device, a
sparse 40 GB file (a `read` that exhausts memory), a link at any depth, or a single 300 MB journal line. Every
read of a session's files goes through this module, which

- refuses anything but a regular file, before and after opening it (`lstat`, then `O_NOFOLLOW | O_NONBLOCK` so a
  FIFO cannot block the open, then `fstat` of the opened file, which must be the one `lstat` saw);
- applies the link rule at every depth between the session folder and the file (`root=`);
- checks a size cap *before* reading (`max_bytes`), and reads at most that much even if the file grows;
- streams line files with a per-line cap (`read_lines`), so one huge line never sits in memory;
- refuses sparse files (holes the file system reports through `SEEK_HOLE`) where a decoder would read them
  (`check_regular(..., dense=True)`, `check_video`).

Violations raise `UnsafePath` (a `SessionError`): one line naming the file, what is wrong, and the fix.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from labrig.errors import UnsafePath

KIB = 1024
MIB = 1024 * KIB
GIB = 1024 * MIB

#: `session.json` and its copy: a few kB in practice (plan, bench, robot, one entry per resume).
MANIFEST_BYTES = 16 * MIB
#: `steps.jsonl` as a whole: some 2 kB a step, so room for ~500,000 steps.
JOURNAL_BYTES = 1 * GIB
#: One journal (or events.jsonl) line: a step record is about 2 kB.
LINE_BYTES = 1 * MIB
#: A per-step tracking summary `tracks/<step>.json`.
SUMMARY_BYTES = 4 * MIB
#: A table: `speeds.csv`, `predictions.csv`, a step's trajectory `tracks/<step>.csv`, a fit's files.
TABLE_BYTES = 256 * MIB
#: A small sidecar: a Photron header, a timestamps CSV, a protocol log's tail.
SIDECAR_BYTES = 64 * MIB
#: Entries in one image-sequence folder under `videos/` (a frame each).
FOLDER_ENTRIES = 1_000_000
#: Below this size a file's holes are not worth refusing (file systems may leave a partial last block).
SPARSE_MIN_BYTES = 4 * MIB

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_LINK_FIX = "labrig never follows links inside a session; replace the link by the real file"
_RESTORE = "restore the file from the session's origin"


def kind_of(mode: int) -> str:
    """A file type in words, for the error message."""
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    return "not a regular file"


def no_links_below(root: Path, path: Path) -> None:
    """Refuse `path` if any part of it below `root` (the folder the operator named) is a symbolic link.

    `root` itself may sit behind links (a mounted share); `path` must be `root` or lie under it by name."""
    root, path = Path(root), Path(path)
    try:
        relative = path.relative_to(root)
    except ValueError:
        raise UnsafePath(f"{path} is not inside {root}", _RESTORE) from None
    current = root
    for part in relative.parts:
        if part in ("..", "."):
            raise UnsafePath(f"{path} is not a normalised path inside {root}", _RESTORE)
        current = current / part
        if current.is_symlink():
            raise UnsafePath(f"{path} goes through the symbolic link {current}", _LINK_FIX)


def _lstat_regular(path: Path) -> os.stat_result:
    st = os.lstat(path)
    if stat.S_ISLNK(st.st_mode):
        raise UnsafePath(f"{path} is a symbolic link", _LINK_FIX)
    if not stat.S_ISREG(st.st_mode):
        raise UnsafePath(f"{path} is {kind_of(st.st_mode)}, not a regular file", _RESTORE)
    return st


def _open_fd(path: Path) -> tuple[int, os.stat_result]:
    """An fd on the regular file at `path` (no link, no FIFO, no device), and its `fstat`."""
    before = _lstat_regular(path)
    try:
        fd = os.open(path, os.O_RDONLY | _NOFOLLOW | _NONBLOCK | _CLOEXEC)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EMLINK):
            raise UnsafePath(f"{path} is a symbolic link", _LINK_FIX) from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UnsafePath(f"{path} is {kind_of(st.st_mode)}, not a regular file", _RESTORE)
        if (st.st_dev, st.st_ino) != (before.st_dev, before.st_ino):
            raise UnsafePath(f"{path} was replaced while it was opened", "retry once nothing else writes there")
        if _NONBLOCK:
            os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd, st


def _refuse_size(path: Path, size: int, max_bytes: int | None, what: str | None) -> None:
    if max_bytes is not None and size > max_bytes:
        raise UnsafePath(f"{path} is {_human(size)}, more than the {_human(max_bytes)} a {what or 'file of its kind'} "
                         "can hold", _RESTORE)


def hole_bytes(fd: int, size: int, most_segments: int = 4096) -> int:
    """Bytes of `fd` that are holes, as the file system reports them (0 where it cannot tell)."""
    seek_data, seek_hole = getattr(os, "SEEK_DATA", None), getattr(os, "SEEK_HOLE", None)
    if seek_data is None or seek_hole is None or size == 0:
        return 0
    holes, offset = 0, 0
    try:
        for _ in range(most_segments):
            try:
                data = os.lseek(fd, offset, seek_data)
            except OSError as exc:
                if exc.errno == errno.ENXIO:  # no data after offset: the rest is a hole
                    return holes + size - offset
                raise
            holes += data - offset
            offset = os.lseek(fd, data, seek_hole)
            if offset >= size:
                return holes
    except OSError:
        return 0  # the file system does not say: count nothing as a hole
    finally:
        os.lseek(fd, 0, os.SEEK_SET)
    return holes + max(0, size - offset)  # more fragments than that: count the rest as holes (only holes fragment)


def _refuse_sparse(path: Path, fd: int, size: int) -> None:
    if size < SPARSE_MIN_BYTES:
        return
    holes = hole_bytes(fd, size)
    if holes > size // 2:
        raise UnsafePath(f"{path} is a sparse file ({_human(size)} long, {_human(holes)} of it holes that hold no "
                         "data)", "a recording is never written that way; restore it from the session's origin")


def check_regular(path: Path, *, root: Path | None = None, max_bytes: int | None = None, what: str | None = None,
                  dense: bool = False) -> os.stat_result:
    """The `stat` of `path` after checking it is a regular file (no link below `root`, no FIFO or device), at most
    `max_bytes` long and, with `dense`, not sparse. For files another library will open (videos, headers)."""
    path = Path(path)
    if root is not None:
        no_links_below(root, path)
    fd, st = _open_fd(path)
    try:
        _refuse_size(path, st.st_size, max_bytes, what)
        if dense:
            _refuse_sparse(path, fd, st.st_size)
    finally:
        os.close(fd)
    return st


def open_regular(path: Path, *, max_bytes: int | None, root: Path | None = None, what: str | None = None,
                 dense: bool = False) -> BinaryIO:
    """A binary reader on the regular file at `path`, checked as `check_regular` does (the caller closes it)."""
    path = Path(path)
    if root is not None:
        no_links_below(root, path)
    fd, st = _open_fd(path)
    try:
        _refuse_size(path, st.st_size, max_bytes, what)
        if dense:
            _refuse_sparse(path, fd, st.st_size)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bytes(path: Path, *, max_bytes: int, root: Path | None = None, what: str | None = None) -> bytes:
    """The bytes of the regular file at `path`, refused beforehand if longer than `max_bytes` (and never more than
    `max_bytes` read, should it grow meanwhile)."""
    with open_regular(path, max_bytes=max_bytes, root=root, what=what) as handle:
        data = handle.read(max_bytes + 1)
    _refuse_size(Path(path), len(data), max_bytes, what)
    return data


def read_text(path: Path, *, max_bytes: int, root: Path | None = None, what: str | None = None) -> str:
    """`read_bytes` decoded as UTF-8 (undecodable bytes replaced, never an exception)."""
    return read_bytes(path, max_bytes=max_bytes, root=root, what=what).decode("utf-8", errors="replace")


@dataclass(frozen=True)
class Line:
    """One line of a line file: its 1-based number, its text (None if longer than the cap) and its length."""

    number: int
    text: str | None
    length: int  # bytes, without the newline
    terminated: bool  # ended by a newline (False only for the last line of the file)

    @property
    def overlong(self) -> bool:
        return self.text is None


def read_lines(path: Path, *, max_line_bytes: int = LINE_BYTES, max_bytes: int | None = JOURNAL_BYTES,
               root: Path | None = None, what: str | None = None, offset: int = 0) -> Iterator[Line]:
    """The lines of the regular file at `path` from byte `offset`, streamed: a line longer than `max_line_bytes`
    is yielded with `text=None` and its bytes skipped without ever being held whole."""
    with open_regular(path, max_bytes=max_bytes, root=root, what=what) as handle:
        if offset:
            handle.seek(offset)
        yield from _lines(handle, max_line_bytes)


def _lines(handle: BinaryIO, max_line_bytes: int) -> Iterator[Line]:
    number = 0
    while True:
        chunk = handle.readline(max_line_bytes + 1)
        if not chunk:
            return
        number += 1
        if chunk.endswith(b"\n"):
            yield Line(number, chunk[:-1].decode("utf-8", errors="replace"), len(chunk) - 1, True)
            continue
        if len(chunk) <= max_line_bytes:  # the last line, without a newline
            yield Line(number, chunk.decode("utf-8", errors="replace"), len(chunk), False)
            return
        length, terminated = len(chunk), False
        while True:  # skip the rest of an overlong line
            chunk = handle.readline(1 * MIB)
            if not chunk:
                break
            if chunk.endswith(b"\n"):
                length += len(chunk) - 1
                terminated = True
                break
            length += len(chunk)
        yield Line(number, None, length, terminated)
        if not terminated:
            return


def tree_files(folder: Path, *, root: Path, max_entries: int = FOLDER_ENTRIES, dense: bool = False) -> list[Path]:
    """Every file under `folder`, after checking that nothing below `root` on the way, and nothing at any depth
    inside `folder`, is a link, and that every entry is a regular file or a real folder (for image sequences)."""
    folder = Path(folder)
    no_links_below(root, folder)
    found: list[Path] = []
    pending = [folder]
    seen = 0
    while pending:
        current = pending.pop()
        try:
            entries = sorted(os.scandir(current), key=lambda e: e.name)
        except OSError as exc:
            raise UnsafePath(f"cannot read the folder {current} ({exc.strerror})", "check its permissions") from None
        for entry in entries:
            seen += 1
            if seen > max_entries:
                raise UnsafePath(f"{folder} holds more than {max_entries:,} entries", _RESTORE)
            mode = entry.stat(follow_symlinks=False).st_mode
            if stat.S_ISLNK(mode):
                raise UnsafePath(f"{entry.path} is a symbolic link", _LINK_FIX)
            if stat.S_ISDIR(mode):
                pending.append(Path(entry.path))
            elif stat.S_ISREG(mode):
                if dense:
                    check_regular(Path(entry.path), dense=True)
                found.append(Path(entry.path))
            else:
                raise UnsafePath(f"{entry.path} is {kind_of(mode)}, not a regular file", _RESTORE)
    return sorted(found)


def check_video(root: Path, path: Path) -> None:
    """Refuse a recording under `root` that a decoder should not open: a link at any depth (also inside an image
    folder), a FIFO or device, a sparse file, or a Photron .mraw longer than its header declares."""
    path = Path(path)
    no_links_below(root, path)
    if not path.exists():  # missing: nothing to open (the caller reports a missing recording its own way)
        return
    if path.is_dir():
        tree_files(path, root=root, dense=True)
        return
    check_regular(path, dense=True, what="recording")
    if path.suffix.lower() in (".cih", ".cihx", ".mraw"):
        header = path if path.suffix.lower() != ".mraw" else next(
            (c for c in (path.with_suffix(".cihx"), path.with_suffix(".cih")) if c.exists() or c.is_symlink()), None)
        mraw = path.with_suffix(".mraw")
        if header is not None:
            check_regular(header, max_bytes=SIDECAR_BYTES, what="Photron header")
        if mraw.exists() or mraw.is_symlink():
            st = check_regular(mraw, dense=True, what="recording")
            if header is not None:
                declared = declared_mraw_bytes(header)
                if declared is not None and st.st_size > declared:
                    raise UnsafePath(f"{mraw} is {_human(st.st_size)}, more than the {_human(declared)} its header "
                                     f"{header.name} declares", _RESTORE)


def declared_mraw_bytes(header: Path) -> int | None:
    """Total Frame × width × height × bits / 8 as a Photron header declares it (None if it cannot be parsed)."""
    from labrig.analysis.video import VideoError
    from labrig.analysis.video.photron_source import read_cih

    try:
        cih = read_cih(header)
        return int(cih["Total Frame"]) * int(cih["Image Width"]) * int(cih["Image Height"]) * int(cih["Color Bit"]) // 8
    except (VideoError, TypeError, ValueError, KeyError):
        return None


def _human(size: int) -> str:
    for unit, factor in (("GB", GIB), ("MB", MIB), ("kB", KIB)):
        if size >= factor:
            return f"{size / factor:.1f} {unit}"
    return f"{size} bytes"


__all__ = ["FOLDER_ENTRIES", "JOURNAL_BYTES", "LINE_BYTES", "MANIFEST_BYTES", "SIDECAR_BYTES", "SUMMARY_BYTES",
           "TABLE_BYTES", "Line", "check_regular", "check_video", "declared_mraw_bytes", "hole_bytes", "kind_of",
           "no_links_below", "open_regular", "read_bytes", "read_lines", "read_text", "tree_files"]
