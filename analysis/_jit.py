"""numba's njit with an on-disk cache that degrades to no cache when no cache directory is writable.

numba checks a cached kernel only against the file that defines it, not the files whose functions it
compiled in: after an edit of `model/fast.py`, the kernel in `model/sweeps.py` would keep running the old code
(likewise `tracking/follow.py` over `tracking/blob.py`). So each package's cache is keyed on all the package's
sources: when any of them changed, its cached kernels are dropped before the first one is loaded.
"""

from __future__ import annotations

import hashlib
import inspect
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numba
from numba.core import event

_STAMP = "labrig-sources.sha256"
_checked: set[str] = set()


def sources_digest(package: Path) -> str:
    """SHA-256 over the Python sources of the folder `package`, in name order."""
    digest = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def drop_stale_cache(cache_dir: Path, package: Path) -> bool:
    """Remove the cached kernels in `cache_dir` unless they were compiled from `package`'s present sources;
    True if they were removed."""
    stamp = cache_dir / _STAMP
    digest = sources_digest(package)
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for path in list(cache_dir.glob("*.nbi")) + list(cache_dir.glob("*.nbc")):
            path.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # another process got there first, or the directory is read-only: numba copes
        return False
    return True


def _guard(dispatcher: Any, func: Callable[..., Any]) -> None:
    cache_dir = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    if cache_dir is None or cache_dir in _checked:
        return
    _checked.add(cache_dir)
    drop_stale_cache(Path(cache_dir), Path(inspect.getfile(func)).resolve().parent)


def jit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """`numba.njit(cache=True, **options)`, falling back to an uncached function on a read-only install."""

    def decorate(func: Callable[..., Any]) -> Any:
        try:
            dispatcher = numba.njit(cache=True, **options)(func)
        except (RuntimeError, OSError):
            # numba raises when no cache locator can write (read-only site-packages and home)
            return numba.njit(cache=False, **options)(func)
        _guard(dispatcher, func)
        return dispatcher

    return decorate


class _FirstCompile(event.Listener):
    """Calls `notify` once, when numba starts compiling a kernel (a cache miss; a cache load fires no event)."""

    def __init__(self, notify: Callable[[str], None]) -> None:
        self._notify = notify
        self._lock = threading.Lock()
        self.fired = False

    def on_start(self, ev: event.Event) -> None:
        with self._lock:
            if self.fired:
                return
            self.fired = True
        dispatcher = (ev.data or {}).get("dispatcher")
        self._notify(getattr(getattr(dispatcher, "py_func", None), "__qualname__", "a kernel"))

    def on_end(self, ev: event.Event) -> None:
        pass


@contextmanager
def on_first_compile(notify: Callable[[str], None]) -> Iterator[None]:
    """Within the block, call `notify(kernel name)` once if numba compiles anything (the cache was cold or stale),
    so a command can say why its first run waits; nothing happens when every kernel loads from the cache."""
    listener = _FirstCompile(notify)
    event.register("numba:compile", listener)
    try:
        yield
    finally:
        event.unregister("numba:compile", listener)
