"""numba's njit with an on-disk cache that degrades to no cache when no cache directory is writable."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba


def jit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """`numba.njit(cache=True, **options)`, falling back to an uncached function on a read-only install."""

    def decorate(func: Callable[..., Any]) -> Any:
        try:
            return numba.njit(cache=True, **options)(func)
        except (RuntimeError, OSError):
            # numba raises when no cache locator can write (read-only site-packages and home)
            return numba.njit(cache=False, **options)(func)

    return decorate
