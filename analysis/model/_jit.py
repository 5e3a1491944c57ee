"""numba's njit with an on-disk cache that degrades to no cache when no cache directory is writable.

numba checks a cached kernel only against the file that defines it, not the files whose functions it
compiled in: after an edit of `fast.py`, the kernel in `sweeps.py` would keep running the old `fast.py` code.
So the cache of this package is keyed on all its sources: when any of them changed, its cached kernels are
dropped before the first one is loaded.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba

_SOURCES = Path(__file__).resolve().parent
_STAMP = "labrig-model-sources.sha256"
_checked: set[str] = set()


def sources_digest() -> str:
    """SHA-256 over the package's Python sources, in name order."""
    digest = hashlib.sha256()
    for path in sorted(_SOURCES.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def drop_stale_cache(cache_dir: Path) -> bool:
    """Remove the cached kernels in `cache_dir` unless they were compiled from today's sources; True if removed."""
    stamp = cache_dir / _STAMP
    digest = sources_digest()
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


def _guard(dispatcher: Any) -> None:
    cache_dir = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    if cache_dir is None or cache_dir in _checked:
        return
    _checked.add(cache_dir)
    drop_stale_cache(Path(cache_dir))


def jit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """`numba.njit(cache=True, **options)`, falling back to an uncached function on a read-only install."""

    def decorate(func: Callable[..., Any]) -> Any:
        try:
            dispatcher = numba.njit(cache=True, **options)(func)
        except (RuntimeError, OSError):
            # numba raises when no cache locator can write (read-only site-packages and home)
            return numba.njit(cache=False, **options)(func)
        _guard(dispatcher)
        return dispatcher

    return decorate
