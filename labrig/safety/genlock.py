"""An exclusive lock per generator on this host: two labrig processes never drive one generator.

The lock is keyed on the generator's identity (`*IDN?` model and serial), so two names for one unit
(`TCPIP0::localhost::...` and `TCPIP0::127.0.0.1::...`, a USB and a LAN resource) are one lock; a unit that
reports no serial is keyed on its normalised VISA resource instead. It is an `flock` on a file in a lock folder; the
kernel drops it when the process dies, so a crash never leaves a stale lock. The file holds the owner's pid for the
error message.

The folder is the user's own (`$XDG_RUNTIME_DIR/labrig/locks`, else `~/.cache/labrig/locks`), mode 0700 and
checked to be a real folder owned by the user, so no other account can squat it, plant a link there, or read
the lock files. Several users sharing one bench PC set `LABRIG_LOCK_DIR` to one folder an administrator made for
them (e.g. group-owned, mode 2770): it is used as it is (never chmod-ed), and a lock file another user created is
locked through a read-only descriptor (`flock` needs no write access).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import stat
from pathlib import Path

from labrig.errors import LabrigError


class GeneratorBusy(LabrigError):
    """Another labrig process on this host holds the generator."""


def lock_dir() -> Path:
    """`LABRIG_LOCK_DIR` as the operator set it, else the user's private lock folder (made 0700 if missing)."""
    shared = os.environ.get("LABRIG_LOCK_DIR")
    if shared:
        folder = Path(shared)
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = Path(runtime) if runtime and _own_private_folder(Path(runtime)) else Path.home() / ".cache"
    folder = base / "labrig" / "locks"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    if not _own_private_folder(folder):
        raise LabrigError(f"the lock folder {folder} is a link, not a folder, or not yours alone",
                          "remove it (labrig makes its own, mode 0700) or set LABRIG_LOCK_DIR")
    return folder


def _own_private_folder(folder: Path) -> bool:
    """True if `folder` is a real folder (not a link) owned by this user; group/other access is removed."""
    try:
        st = os.lstat(folder)
    except OSError:
        return False
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
        return False
    if st.st_mode & 0o077:
        try:
            os.chmod(folder, 0o700, follow_symlinks=False)
        except (OSError, NotImplementedError):
            return False
    return True


def normalise(resource: str) -> str:
    """`tcpip0::10.0.0.5::5025::socket ` and `TCPIP0::10.0.0.5::5025::SOCKET` are one generator."""
    return "::".join(part.strip() for part in resource.strip().upper().split("::"))


def identity_key(model: str, serial: str) -> str | None:
    """What names one generator whatever the resource string: model and serial (None without a real serial)."""
    serial = serial.strip().upper()
    if serial in ("", "0", "NONE", "N/A"):
        return None
    return f"IDN::{model.strip().upper()}::{serial}"


class GeneratorLock:
    """Held from just after identification (`*IDN?`, which changes nothing) until the generator is released;
    `identity` (see `identity_key`) keys it, else the resource string."""

    def __init__(self, resource: str, identity: str | None = None, label: str | None = None) -> None:
        self.resource = resource
        self.label = label or resource  # how the error names the generator
        key = hashlib.sha256((identity or normalise(resource)).encode()).hexdigest()[:24]
        self.path = lock_dir() / f"generator-{key}.lock"
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        except PermissionError:  # another user's lock file in a shared LABRIG_LOCK_DIR: flock needs no write access
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise GeneratorBusy(f"generator {self.label} is in use by another labrig process (pid {owner})",
                                "wait for that sweep to finish or stop it; two processes must never drive one "
                                "generator") from None
        except BaseException:
            os.close(fd)
            raise
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:  # opened read-only: the lock holds, only the pid for the message is missing
            pass
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.ftruncate(fd, 0)
            except OSError:
                pass
            os.close(fd)  # closing the descriptor drops the flock

    def __enter__(self) -> GeneratorLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
