"""ReadAhead: a reader thread that gives exactly what a plain loop would, in order, and never outlives its block."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import pytest

from labrig.analysis.video.read_ahead import DEFAULT_DEPTH, ReadAhead, depth_for


def _stopped(reader: ReadAhead[object]) -> bool:
    thread = reader._reader
    return thread is not None and not thread.is_alive()


class SlowSource:
    """A source whose items take a while to read, and which refuses to close while one is being read."""

    def __init__(self, count: int = 10_000, delay_s: float = 0.002) -> None:
        self.count, self.delay_s = count, delay_s
        self.inside = threading.Event()
        self.closed_while_reading = False

    def __iter__(self) -> Iterator[int]:
        for k in range(self.count):
            self.inside.set()
            time.sleep(self.delay_s)
            self.inside.clear()
            yield k

    def close(self) -> None:
        self.closed_while_reading = self.inside.is_set()


def test_items_arrive_in_order() -> None:
    with ReadAhead(iter(range(1000)), depth=3) as items:
        assert list(items) == list(range(1000))
    assert _stopped(items)


def test_an_error_arrives_after_the_items_before_it() -> None:
    def broken() -> Iterator[int]:
        yield from range(7)
        raise ValueError("frame 7 does not decode")

    got: list[int] = []
    with pytest.raises(ValueError, match="frame 7 does not decode"), ReadAhead(broken()) as items:
        for item in items:
            got.append(item)
    assert got == list(range(7))
    assert _stopped(items)


def test_the_reader_runs_at_most_depth_ahead() -> None:
    produced = 0
    reached = threading.Event()

    def counting() -> Iterator[int]:
        nonlocal produced
        for k in range(100):
            produced += 1
            if produced == 1 + 4 + 1:
                reached.set()
            yield k

    with ReadAhead(counting(), depth=4) as items:
        iterator = iter(items)
        assert next(iterator) == 0
        assert reached.wait(10.0), "the reader did not fill its buffer"
        time.sleep(0.1)  # were it unbounded, it would read on now
        assert produced == 1 + 4 + 1  # taken (1) + queued (4) + the one read and waiting for a slot
        assert list(iterator) == list(range(1, 100))


@pytest.mark.parametrize("stop", [KeyError, KeyboardInterrupt, "break"])
def test_the_source_is_closed_only_after_the_reader_left_it(stop: type[BaseException] | str) -> None:
    source = SlowSource()
    with contextlib.suppress(KeyError, KeyboardInterrupt):
        try:
            with ReadAhead(source, depth=2) as items:
                for item in items:
                    if item == 5:
                        if stop == "break":
                            break
                        raise stop(item)  # type: ignore[operator]
        finally:
            source.close()  # as `with open_video(...) as source, ReadAhead(source)` does after the reader's exit
    assert _stopped(items)
    assert not source.closed_while_reading


def test_a_ctrl_c_while_waiting_for_the_reader_does_not_cut_the_wait_short(monkeypatch: pytest.MonkeyPatch) -> None:
    source = SlowSource(delay_s=0.05)
    items = ReadAhead(source, depth=2)
    iterator = iter(items)
    next(iterator)
    assert items._reader is not None
    real_join = items._reader.join
    calls = 0

    def interrupted_join(timeout: float | None = None) -> None:
        nonlocal calls
        calls += 1
        if calls == 1:
            raise KeyboardInterrupt
        real_join(timeout)

    monkeypatch.setattr(items._reader, "join", interrupted_join)
    with pytest.raises(KeyboardInterrupt):
        items.close()
    assert calls == 2 and _stopped(items)
    source.close()
    assert not source.closed_while_reading


def test_iterating_after_close_ends_rather_than_hangs() -> None:
    items = ReadAhead(iter(range(10_000)), depth=2)
    iterator = iter(items)
    assert next(iterator) == 0
    items.close()
    rest = list(iterator)  # what was queued, then the end
    assert rest == list(range(1, 1 + len(rest))) and len(rest) <= 3


def test_depth_keeps_large_frames_within_the_budget() -> None:
    assert depth_for(1280 * 720) == DEFAULT_DEPTH
    assert depth_for(2048 * 2048 * 2) == 8  # 16-bit 4 MP frames: 8 x 8 MiB = 64 MiB
    assert depth_for(10**9) == 2


def test_misuse_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        ReadAhead(iter([]), depth=0)
    with ReadAhead(iter([1, 2])) as items:
        assert list(items) == [1, 2]
        with pytest.raises(RuntimeError, match="iterated once"):
            list(items)
