"""The one factory of local process pools: spawned workers, for analysis/ and (through labrig.executor) labrig.

It lives at the lowest layer that needs one (the model's reference sweeps), since analysis/ must not import labrig/.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported when a pool is made, so importing this module (and labrig.executor) stays light
    from concurrent.futures import ProcessPoolExecutor


def spawn_pool(processes: int, initializer: Callable[..., None] | None = None,
               initargs: tuple[Any, ...] = ()) -> ProcessPoolExecutor:
    """A process pool of `processes` spawned workers: every local process pool of labrig is one of these.

    "spawn", not fork: a forked child of a process whose OpenMP/BLAS/OpenCV threads already ran can deadlock.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=processes, mp_context=multiprocessing.get_context("spawn"),
                               initializer=initializer, initargs=initargs)
