"""An exclusive lock per generator on this host: two labrig processes never drive one generator.

The lock is keyed on the generator's identity (`*IDN?` model and serial), so two names for one unit
(`TCPIP0::localhost::...` and `TCPIP0::127.0.0.1::...`, a USB and a LAN resource) are one lock; a unit that
reports no serial is keyed on its normalised VISA resource instead. It is an `flock` on a file in a host-wide folder
(`LABRIG_LOCK_DIR`, default `<tmp>/labrig-locks`); the kernel drops it when the process dies, so a crash never
leaves a stale lock. The file holds the owner's pid for the error message only.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import tempfile
from pathlib import Path

from labrig.errors import LabrigError


class GeneratorBusy(LabrigError):
    """Another labrig process on this host holds the generator."""


def lock_dir() -> Path:
    folder = Path(os.environ.get("LABRIG_LOCK_DIR") or Path(tempfile.gettempdir()) / "labrig-locks")
    folder.mkdir(parents=True, exist_ok=True)
    try:
        os.chmod(folder, 0o1777)  # shared by every user of the bench PC, like /tmp
    except OSError:
        pass
    return folder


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
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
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
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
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
