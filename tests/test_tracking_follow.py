"""The compiled steady-follow step (`follow.follow`) decides exactly as the tracker's Python path does.

Each scene is tracked twice from the same frames: as shipped (the compiled step takes the steady frames), and
with the compiled step refusing every frame, so that the Python path (`_follow`, `_accept`, re-acquisition)
takes them all. The fixes must agree to the last bit, frame by frame, in scenes that reach every branch the
compiled step handles: accepted, accepted with a glint masked, covered by a passing glint, and the frames it
hands back (a dot leaving the frame, a jump).
"""

from __future__ import annotations

import numpy as np
import pytest
from tracking_scenes import Glint, TestScene, steady_track

from labrig.analysis.tracking import DotTracker, TrackOptions, follow

SCENES = {
    "glint passing over": (TestScene(dot_radius=7.0, seed=4, glints=(
        Glint(-20.0, -1.0, 3.0, follows_dot=True, velocity=(0.7, 0.03)),)),
        steady_track(60, (120.3, 110.7), 0.5, 20.0)),
    "glint nearby, MJPEG": (TestScene(dot_radius=7.0, seed=3, jpeg_quality=90, glints=(
        Glint(14.0, 0.0, 3.0, follows_dot=True),)), steady_track(40, (100.2, 118.6), 0.8)),
    "leaves the frame": (TestScene(noise_sigma=3.0, seed=1), steady_track(50, (250.0, 120.0), 2.5)),
    "jumps": (TestScene(seed=2), np.concatenate([steady_track(15, (100.0, 100.0), 0.5),
                                                  steady_track(15, (160.0, 140.0), 0.5)])),
    "dark dot": (TestScene(dot_level=30.0, body_level=200.0, floor_level=120.0, seed=6),
                 steady_track(30, (120.0, 100.0), 0.7)),
    "16-bit": (TestScene(seed=7, glints=(Glint(13.0, 2.0, 3.0, follows_dot=True),)),
               steady_track(30, (140.0, 90.0), 0.6, 30.0)),
}
OPTIONS = {"dark dot": {"polarity": "dark"}}


def _frames(name: str) -> list[np.ndarray]:
    scene, positions = SCENES[name]
    frames = scene.frames(positions)
    return [frame.astype(np.uint16) * 257 for frame in frames] if name == "16-bit" else frames


def _track(frames: list[np.ndarray], **options: object) -> tuple[list[tuple], DotTracker]:
    tracker = DotTracker(TrackOptions(**options))
    return [tuple(tracker.update(frame)) for frame in frames], tracker


def _watch(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Route the tracker's calls of the compiled step through a wrapper; returns the statuses it gives."""
    statuses: list[int] = []
    compiled = follow.follow

    def noting(*args: object) -> int:
        statuses.append(compiled(*args))
        return statuses[-1]

    monkeypatch.setattr(follow, "follow", noting)
    return statuses


@pytest.mark.parametrize("name", SCENES)
def test_compiled_steady_step_matches_the_python_path(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    frames = _frames(name)
    settled = _watch(monkeypatch)
    fast, fast_tracker = _track(frames, **OPTIONS.get(name, {}))
    monkeypatch.setattr(follow, "follow", lambda *args: follow.FALLBACK)
    slow, slow_tracker = _track(frames, **OPTIONS.get(name, {}))
    assert sum(s != follow.FALLBACK for s in settled) >= len(frames) // 3  # the compiled step did the work
    assert [(f[0], f[4]) for f in fast] == [(f[0], f[4]) for f in slow]  # found, status
    np.testing.assert_array_equal(_numbers(fast), _numbers(slow))  # x, y, quality, masked (NaN where lost)
    assert fast_tracker.reacquisitions == slow_tracker.reacquisitions
    assert fast_tracker.reference == slow_tracker.reference


def _numbers(fixes: list[tuple]) -> np.ndarray:
    return np.array([(f[1], f[2], f[3], f[5]) for f in fixes])


def test_every_branch_of_the_compiled_step_is_reached(monkeypatch: pytest.MonkeyPatch) -> None:
    statuses = _watch(monkeypatch)
    for name in SCENES:
        _track(_frames(name), **OPTIONS.get(name, {}))
    assert {follow.OK, follow.COVERED, follow.FALLBACK} <= set(statuses)


def test_feed_and_fixes_give_what_update_gives() -> None:
    frames = _frames("glint passing over")
    fixes, _ = _track(frames)
    tracker = DotTracker(TrackOptions())
    found = [tracker.feed(frame) for frame in frames]
    log = tracker.fixes()
    assert found == [f[0] for f in fixes] == log.found.tolist()
    assert log.status == [f[4] for f in fixes]
    np.testing.assert_array_equal(np.column_stack([log.x, log.y, log.quality, log.masked]), _numbers(fixes))
    assert [tuple(tracker.fix_at(i)) for i in range(len(frames))][5] == fixes[5]
