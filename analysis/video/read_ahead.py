"""Decode a video on a background thread ahead of its consumer, so that decoding overlaps tracking.

OpenCV's `read` and the tracker's compiled kernels both release the GIL, so on two cores the two run side by
side. Frames, the end of the video and a reader's error reach the consumer in file order, exactly as a plain
loop over the source would give them. Frames are handed over one at a time, as soon as each is decoded:
batching them, or letting the consumer poll, measured slower (`bench/tracking.py`), since a frame tracked
while it is still in the cache costs less to read.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import Generic, TypeVar

Item = TypeVar("Item")

# How far the reader may run ahead: enough to keep decoding while the tracker first acquires the dot
# (about 5 ms on a 1280x720 frame, some 27 raw frames); 32 8-bit 1280x720 frames are 30 MB.
DEFAULT_DEPTH = 32
BUFFER_BYTES = 64 * 2**20  # `depth_for` keeps larger frames (16-bit, megapixel sequences) within this


def depth_for(frame_bytes: int, budget: int = BUFFER_BYTES) -> int:
    """Read-ahead depth for frames of `frame_bytes`: DEFAULT_DEPTH, or fewer (at least 2) within `budget`."""
    return max(2, min(DEFAULT_DEPTH, budget // max(1, frame_bytes)))
_END = object()
_POLL_S = 0.05  # how often a blocked reader checks whether its consumer has gone


class _Failure:
    """An exception raised by the reader, carried to the consumer in its place in the stream."""

    def __init__(self, error: BaseException) -> None:
        self.error = error


class ReadAhead(Generic[Item]):
    """Iterate `items` on a thread up to `depth` items ahead; use it as a context manager, so that the thread
    has stopped before the source it reads is closed."""

    def __init__(self, items: Iterable[Item], depth: int = DEFAULT_DEPTH) -> None:
        if depth < 1:
            raise ValueError(f"read-ahead depth {depth} must be at least 1")
        self._items = items
        # Two C-level queues (cheaper per frame than queue.Queue): items to the consumer, and the free slots
        # that bound how far ahead the reader may run.
        self._ready: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._slots: queue.SimpleQueue[None] = queue.SimpleQueue()
        for _ in range(depth):
            self._slots.put(None)
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None

    def __enter__(self) -> ReadAhead[Item]:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Item]:
        if self._reader is not None:
            raise RuntimeError("a ReadAhead is iterated once")
        self._reader = threading.Thread(target=self._produce, name="labrig-read-ahead", daemon=True)
        self._reader.start()
        try:
            while True:
                entry = self._ready.get()
                self._slots.put(None)
                if entry is _END:
                    return
                if isinstance(entry, _Failure):
                    raise entry.error
                yield entry  # type: ignore[misc]
        finally:  # also when the consumer drops the iterator without closing
            self._stop.set()

    def close(self) -> None:
        """Stop the reader and wait for it (it finishes the item it is reading); safe to call twice.

        A Ctrl-C during the wait does not cut it short: the source must not be released while the reader is
        still inside it (a capture released mid-`read` can crash FFmpeg). The interrupt is raised afterwards.
        """
        self._stop.set()
        if self._reader is None:
            return
        interrupted: BaseException | None = None
        while True:
            try:
                self._reader.join()
                break
            except KeyboardInterrupt as exc:
                interrupted = exc
        if interrupted is not None:
            raise interrupted

    def _offer(self, entry: object) -> bool:
        """Queue `entry` once a slot is free; False if the consumer has gone meanwhile."""
        while not self._stop.is_set():
            try:
                self._slots.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            self._ready.put(entry)
            return True
        return False

    def _produce(self) -> None:
        try:
            for item in self._items:
                if not self._offer(item):
                    return
        except BaseException as error:  # noqa: BLE001 - re-raised in the consumer's thread, in order
            self._offer(_Failure(error))
        finally:  # past the slot limit: whatever happened, a consumer still iterating reaches the end
            self._ready.put(_END)
