"""Decoding ahead on a helper thread: same frames in the same order, errors where they happened, early exit."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from labrig.analysis.tracking import TrackOptions, analyze_video
from labrig.analysis.video.prefetch import prefetched
from labrig.drivers.sim.scene import SceneStyle
from labrig.drivers.sim.synthvideo import poses_from_speed, write_synthetic_video


def test_prefetched_keeps_order_raises_in_place_and_stops_early() -> None:
    def frames_then_error():  # type: ignore[no-untyped-def]
        yield from range(5)
        raise ValueError("truncated")

    seen = []
    with pytest.raises(ValueError, match="truncated"):
        for item in prefetched(frames_then_error(), depth=2, batch=2):
            seen.append(item)
    assert seen == [0, 1, 2, 3, 4]
    produced = []

    def endless():  # type: ignore[no-untyped-def]
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    for item in prefetched(endless(), depth=3, batch=4):
        if item == 10:
            break
    assert 10 <= len(produced) <= 12 + (3 + 2) * 4  # the reader stopped soon after the consumer left
    assert not [t for t in threading.enumerate() if t.name == "labrig-decode"]


@pytest.mark.parametrize("codec", ["MJPG", "raw"])
def test_analyze_video_gives_the_same_track_with_and_without_prefetch(tmp_path: Path, codec: str) -> None:
    style = SceneStyle(width=320, height=240, noise_sigma=3.0)
    poses = poses_from_speed(4.0, 45, 60.0, 10.0, start_px=(80.0, 120.0), heading_rad=0.0)
    path = write_synthetic_video(tmp_path / f"v_{codec}.avi", poses, 60.0, style, codec)
    options = TrackOptions(px_per_mm=10.0, fps=60.0, forward="+x")
    ahead, inline = analyze_video(path, options), analyze_video(path, options, prefetch=False)
    assert ahead.track.equals(inline.track)
    assert ahead.summary == inline.summary
