"""Issue 29: hard cases the per-frame quality test must get right, each rendered here with the simulator's robot
(bright dot of radius 8 px on the dark body, sensor noise σ 4) at 320 x 240, which shows each case as a full
frame would: a partly covered dot is flagged, heavy compression does not throw good frames away, a glint next to
or over the dot is masked so the frame is measured, and no biased fix is accepted.
"""

from __future__ import annotations

import math
from collections import Counter

import cv2
import numpy as np
import pytest
from tracking_scenes import _distance_for_overlap, _paint_disk
from video_fixtures import FPS, render_frames, small_style

from labrig.analysis.tracking import DotTracker, Fix, TrackOptions
from labrig.drivers.sim.scene import SceneStyle
from labrig.drivers.sim.synthvideo import steady_poses

STYLE = small_style(noise_sigma=4.0)
START = (120.0, 120.3)


def painted(frame: np.ndarray, x: float, y: float, radius: float, level: float) -> np.ndarray:
    """`frame` with an area-integrated disk painted over it (an occluder or a glint)."""
    image = frame.astype(float)
    _paint_disk(image, x, y, radius, level)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def track(frames: list[np.ndarray], poses: np.ndarray) -> tuple[list[Fix], np.ndarray]:
    tracker = DotTracker(TrackOptions())
    fixes = [tracker.update(frame) for frame in frames]
    errors = np.array([math.hypot(f.x - x, f.y - y) if f.found else np.nan
                       for f, (x, y, _) in zip(fixes, poses, strict=True)])
    return fixes, errors


@pytest.mark.parametrize("side_deg", [0.0, 110.0, 250.0])
def test_a_dot_forty_percent_covered_for_ten_frames_is_flagged(side_deg: float) -> None:
    poses = steady_poses(50, FPS, 3.0, 10.0, start_px=START)
    frames = render_frames(poses, STYLE)
    distance = _distance_for_overlap(8.0, 10.0, 0.4)  # a body-coloured disk of radius 10 px over 40 % of the dot
    a = math.radians(side_deg)
    for i in range(20, 30):
        x, y, _ = poses[i]
        frames[i] = painted(frames[i], x + distance * math.cos(a), y + distance * math.sin(a), 10.0, STYLE.body_level)
    fixes, errors = track(frames, poses)
    # the old tracker accepted every covered frame as "ok", up to 2.7 px off
    assert [f.status for f in fixes[20:30]] == ["covered"] * 10
    assert all(f.found for i, f in enumerate(fixes) if not 20 <= i < 30)
    assert np.nanmax(errors) < 0.15


def jpeg(frame: np.ndarray, quality: int) -> np.ndarray:
    """A frame through JPEG at `quality` (colour, 4:2:0, as a webcam's MJPEG stream), back to grey."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_jpeg_quality_20_slow_video_keeps_its_good_frames(seed: int) -> None:
    # full frames here: JPEG's blocks fall differently on a 1280 x 720 frame's robot than on the small scene's.
    # The old rule (ringing above the plateau taken for a glint) rejected 3, 13 and 10 of these 120 as covered.
    poses = steady_poses(120, FPS, 0.3, 10.0, start_px=(600.0 + 0.37 * seed, 360.3 + 0.21 * seed))
    frames = [jpeg(frame, 20) for frame in render_frames(poses, SceneStyle(noise_sigma=4.0, seed=seed))]
    tracker = DotTracker(TrackOptions(), lossy=True)  # as analyze_video makes it for an MJPEG file
    fixes = [tracker.update(frame) for frame in frames]
    lost = [f.status for f in fixes if not f.found]
    assert len(lost) <= 0.05 * len(fixes), Counter(lost)
    errors = [math.hypot(f.x - x, f.y - y) for f, (x, y, _) in zip(fixes, poses, strict=True) if f.found]
    assert max(errors) < 0.3


@pytest.mark.parametrize("offset_y", [0.0, 4.0, 9.0])
def test_a_static_glint_crossed_by_the_dot_never_leaves_a_biased_fix(offset_y: float) -> None:
    poses = steady_poses(80, FPS, 6.0, 10.0, start_px=START)  # 1 px per frame across a fixed saturated spot
    glint = (START[0] + 40.0, START[1] + offset_y)
    frames = [painted(frame, *glint, 3.0, 255.0) for frame in render_frames(poses, STYLE)]
    fixes, errors = track(frames, poses)
    found = np.array([f.found for f in fixes])
    assert found.sum() >= 40
    assert np.nanmax(errors) <= 0.5
    assert {f.status for f, ok in zip(fixes, found, strict=True) if not ok} <= {"covered", "not-the-dot", "jump"}


def test_a_glint_flickering_on_the_body_next_to_the_dot_is_masked_and_the_frames_measured() -> None:
    poses = steady_poses(60, FPS, 3.0, 10.0, start_px=START)
    plain = render_frames(poses, STYLE)
    lit = render_frames(poses, STYLE.model_copy(update={"glint": True, "glint_offset_px": (13.0, 0.0)}))
    frames = [lit[i] if i % 2 == 0 else plain[i] for i in range(len(poses))]
    fixes, errors = track(frames, poses)
    found = np.array([f.found for f in fixes])
    assert found.mean() >= 0.7, Counter(f.status for f in fixes)  # the old tracker dropped 43 % as covered
    assert sum(f.masked > 0 for f in fixes[::2] if f.found) >= 20  # measured with the glint masked out
    assert np.nanmax(errors) < 0.2
