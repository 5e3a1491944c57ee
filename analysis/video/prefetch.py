"""Decode ahead on a background thread, so decoding the next frames overlaps tracking the current one.

OpenCV's decoders and the tracker's numba kernel both release the GIL, so on two cores a video is tracked
at close to its decode rate instead of at decode time plus tracking time. Frames, and an error raised by
the reader, reach the consumer in order; leaving the loop early stops the thread.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_DONE = object()


def prefetched(items: Iterable[T], depth: int = 4, batch: int = 8) -> Iterator[T]:
    """Iterate `items`, read on a helper thread at most `depth` batches of `batch` ahead (batches keep the
    thread hand-over off the per-frame cost); re-raises the reader's exception after the items before it."""
    buffer: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def offer(item: object) -> bool:
        while not stop.is_set():
            try:
                buffer.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def read() -> None:
        chunk: list[object] = []
        try:
            for item in items:
                chunk.append(item)
                if len(chunk) >= batch:
                    if not offer(chunk):
                        return
                    chunk = []
        except BaseException as exc:  # handed to the consumer, which raises it where the frame would be
            if chunk:
                offer(chunk)
            offer((_DONE, exc))
            return
        if chunk:
            offer(chunk)
        offer((_DONE, None))

    worker = threading.Thread(target=read, name="labrig-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = buffer.get()
            if isinstance(item, tuple):
                if item[1] is not None:
                    raise item[1]
                return
            yield from item
    finally:
        stop.set()
        worker.join()
