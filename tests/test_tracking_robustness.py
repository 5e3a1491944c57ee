"""Bad input and hard cases: no dot, a dot that leaves or is hidden, seeds and ROIs, broken files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from video_fixtures import FPS, position_errors, render_frames, rms, small_style

from labrig.analysis.tracking import DotTracker, TrackOptions, analyze_video
from labrig.analysis.video import VideoError
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle
from labrig.drivers.sim.synthvideo import rest_poses, steady_poses, write_synthetic_video

STYLE = SceneStyle(noise_sigma=6.0, blur_px=4.0)


def test_video_without_a_dot_reports_it_and_invents_nothing(tmp_path: Path) -> None:
    path = write_synthetic_video(tmp_path / "empty_floor.avi", rest_poses(30, -500.0, -500.0), FPS, STYLE)
    result = analyze_video(path, TrackOptions(px_per_mm=10.0))
    summary = result.summary
    assert summary.frames == 30 and summary.frames_found == 0
    assert "no dot found" in summary.lost_reason and "\n" not in summary.lost_reason
    assert summary.speed_mm_s is None and summary.direction is None
    assert result.track[["x_px", "y_px", "x_mm", "y_mm"]].isna().all().all()
    assert not result.track["found"].any()


def test_dot_leaving_the_frame_keeps_partial_results(tmp_path: Path) -> None:
    poses = steady_poses(60, FPS, 100.0, 10.0, start_px=(1120.0, 300.0))
    path = write_synthetic_video(tmp_path / "exit.avi", poses, FPS, STYLE)
    result = analyze_video(path, TrackOptions(px_per_mm=10.0))
    track, summary = result.track, result.summary
    inside = poses[:, 0] < 1280 - 20  # dot (radius 8 + soft edge) fully inside with a margin
    assert track["found"].to_numpy()[inside].all()
    assert not track["found"].to_numpy()[poses[:, 0] > 1280 + 10].any()
    assert rms(position_errors(track, poses)) < 0.1
    assert summary.lost_reason.startswith("dot left the frame at frame")
    assert any("at-edge" in w for w in summary.warnings)
    assert summary.speed_mm_s == pytest.approx(100.0, rel=0.005)
    assert track.loc[~track["found"], ["x_px", "y_px"]].isna().all().all()


def occluded_frames(poses: np.ndarray, hidden: range) -> list[np.ndarray]:
    """Frames where the dot is painted over (body-coloured) during `hidden`."""
    visible = render_frames(poses, STYLE)
    covered = render_frames(poses, STYLE.model_copy(update={"dot_level": STYLE.body_level}))
    return [covered[i] if i in hidden else visible[i] for i in range(len(poses))]


def test_hidden_dot_is_lost_then_reacquired() -> None:
    poses = steady_poses(50, FPS, 30.0, 10.0, start_px=(300.0, 360.0))
    frames = occluded_frames(poses, range(20, 30))
    tracker = DotTracker(TrackOptions())
    fixes = [tracker.update(frame) for frame in frames]
    assert [f.found for f in fixes] == [not (20 <= i < 30) for i in range(50)]
    assert all(math.isnan(f.x) and f.status in ("not-found", "low-quality") for f in fixes[20:30])
    assert fixes[30].status in ("ok", "reacquired")  # the predicted, widened window or a full-frame search
    errors = [math.hypot(f.x - x, f.y - y) for f, (x, y, _) in zip(fixes, poses) if f.found]
    assert max(errors) < 0.3


def test_jump_beyond_the_window_is_found_by_full_frame_search() -> None:
    poses = rest_poses(20, 300.0, 300.0)
    poses[10:, :2] = (900.0, 500.0)
    tracker = DotTracker(TrackOptions())
    fixes = [tracker.update(frame) for frame in render_frames(poses, STYLE)]
    assert all(f.found for f in fixes) and fixes[10].status == "reacquired"
    assert math.hypot(fixes[15].x - 900.0, fixes[15].y - 500.0) < 0.2


def two_robots(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    """One frame with two robots: both drawn on the same (noise-free) floor."""
    renderer = SceneRenderer(SceneStyle())
    first, second = renderer.render(*a).astype(int), renderer.render(*b).astype(int)
    floor = renderer.render(-500.0, -500.0).astype(int)
    return np.clip(first + second - floor, 0, 255).astype(np.uint8)


def test_seed_or_roi_choose_which_dot_to_follow() -> None:
    frame = two_robots((300.0, 300.0), (900.4, 450.6))
    for options in (TrackOptions(seed=(905.0, 445.0)), TrackOptions(roi=(800, 350, 250, 200))):
        fix = DotTracker(options).update(frame)
        assert fix.found and math.hypot(fix.x - 900.4, fix.y - 450.6) < 0.05
    wrong_seed = DotTracker(TrackOptions(seed=(600.0, 100.0))).update(frame)
    assert not wrong_seed.found and math.isnan(wrong_seed.x)


def test_speck_on_the_floor_is_not_taken_for_the_dot() -> None:
    floor = SceneRenderer(SceneStyle(specks=60)).render(-500.0, -500.0)
    fix = DotTracker(TrackOptions()).update(floor)
    assert not fix.found


def test_dot_touching_the_frame_edge_is_flagged_not_guessed() -> None:
    frames = render_frames(rest_poses(3, 300.0, 300.0), SceneStyle()) + \
        render_frames(rest_poses(2, 3.0, 300.0), SceneStyle())
    tracker = DotTracker(TrackOptions())
    fixes = [tracker.update(frame) for frame in frames]
    assert [f.found for f in fixes] == [True, True, True, False, False]
    assert fixes[3].status in ("at-edge", "not-found") and math.isnan(fixes[3].x)


def test_truncated_video_gives_partial_results_with_a_warning(tmp_path: Path) -> None:
    poses = steady_poses(40, FPS, 20.0, 10.0, start_px=(100.0, 120.0))
    path = write_synthetic_video(tmp_path / "cut.avi", poses, FPS, small_style(noise_sigma=3.0), "raw")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    calls: list[tuple[int, int | None]] = []
    result = analyze_video(path, TrackOptions(px_per_mm=10.0), progress=lambda done, total: calls.append((done, total)))
    assert calls == [(i + 1, 40) for i in range(result.summary.frames)]
    assert 0 < result.summary.frames < 40 and result.summary.frames_found == result.summary.frames
    assert "good frames of 40" in result.summary.lost_reason
    assert any("truncated" in w for w in result.summary.warnings)
    assert result.summary.speed_mm_s == pytest.approx(20.0, rel=0.01)


def test_unreadable_files_raise_video_error(tmp_path: Path) -> None:
    text = tmp_path / "log.avi"
    text.write_text("not a video\n" * 20)
    with pytest.raises(VideoError, match="not a video"):
        analyze_video(text)
    no_frames = tmp_path / "none.avi"
    import cv2

    cv2.VideoWriter(str(no_frames), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (64, 48), False).release()
    with pytest.raises(VideoError, match="no frames"):
        analyze_video(no_frames)


def test_forward_auto_takes_the_body_axis(tmp_path: Path) -> None:
    heading = math.radians(-35.0)
    poses = steady_poses(40, FPS, 15.0, 10.0, start_px=(500.0, 400.0), heading_rad=heading)
    path = write_synthetic_video(tmp_path / "auto.avi", poses, FPS, STYLE)
    summary = analyze_video(path, TrackOptions(px_per_mm=10.0, forward="auto")).summary
    assert summary.forward_from == "auto (body orientation)"
    assert summary.forward_deg == pytest.approx(325.0, abs=1.0)
    assert summary.speed_mm_s == pytest.approx(15.0, rel=0.01)
    assert any("front from back" in w for w in summary.warnings)


def test_fast_exit_without_an_edge_frame_is_still_called_leaving(tmp_path: Path) -> None:
    poses = steady_poses(20, FPS, 600.0, 10.0, start_px=(1150.0, 300.0))  # 100 px per frame: no frame at the edge
    path = write_synthetic_video(tmp_path / "dash.avi", poses, FPS, SceneStyle(noise_sigma=3.0), "raw")
    summary = analyze_video(path, TrackOptions(px_per_mm=10.0)).summary
    assert summary.frames_found == 2 and summary.lost_reason.startswith("dot left the frame at frame 2")
