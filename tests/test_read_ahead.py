"""ReadAhead: a reader thread that gives exactly what a plain loop would, in order, and never outlives its block."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from labrig.analysis.video.read_ahead import ReadAhead


def _readers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "labrig-read-ahead"]


def test_items_arrive_in_order() -> None:
    with ReadAhead(iter(range(1000)), depth=3) as items:
        assert list(items) == list(range(1000))
    assert not _readers()


def test_an_error_arrives_after_the_items_before_it() -> None:
    def broken() -> Iterator[int]:
        yield from range(7)
        raise ValueError("frame 7 does not decode")

    got: list[int] = []
    with pytest.raises(ValueError, match="frame 7 does not decode"), ReadAhead(broken()) as items:
        for item in items:
            got.append(item)
    assert got == list(range(7))


def test_the_reader_runs_at_most_depth_ahead() -> None:
    produced = 0

    def counting() -> Iterator[int]:
        nonlocal produced
        for k in range(100):
            produced += 1
            yield k

    with ReadAhead(counting(), depth=4) as items:
        iterator = iter(items)
        assert next(iterator) == 0
        time.sleep(0.3)  # ample time to read all 100 if it were unbounded
        # taken (1) + queued (4) + the one read and waiting for a slot
        assert produced <= 1 + 4 + 1
        assert list(iterator) == list(range(1, 100))


def test_leaving_early_stops_the_reader_before_the_block_ends() -> None:
    closed = threading.Event()

    def endless() -> Iterator[int]:
        try:
            k = 0
            while True:
                yield k
                k += 1
        finally:
            closed.set()

    source = endless()
    with ReadAhead(source, depth=2) as items:
        for item in items:
            if item == 3:
                break
    assert not _readers()  # joined: the source may now be released safely
    source.close()
    assert closed.is_set()


def test_an_error_in_the_consumer_stops_the_reader() -> None:
    with pytest.raises(KeyError), ReadAhead(iter(range(10_000)), depth=2) as items:
        for item in items:
            if item == 5:
                raise KeyError(item)
    assert not _readers()


def test_misuse_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        ReadAhead(iter([]), depth=0)
    with ReadAhead(iter([1, 2])) as items:
        assert list(items) == [1, 2]
        with pytest.raises(RuntimeError, match="iterated once"):
            list(items)
