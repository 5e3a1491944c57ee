"""Tracking accuracy on 1280x720 synthetic videos with sub-pixel ground truth (the issue's "must show")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from video_fixtures import FPS, position_errors, render_frames, rms, small_style, write_photron

from labrig.analysis.kinematics import along_axis, signed_velocity
from labrig.analysis.tracking import DotTracker, TrackOptions, analyze_video
from labrig.drivers.sim.scene import SceneStyle
from labrig.drivers.sim.synthvideo import rest_poses, reversal_poses, steady_poses, write_synthetic_video

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("tracking_accuracy")

FRAMES = 60
REVERSAL_FRAMES = 90
PX_PER_MM = 10.0
HEADING_DEG = 30.0

CLEAN = SceneStyle(noise_sigma=2.0)
NOISY_BLUR = SceneStyle(noise_sigma=10.0, blur_px=6.0, defocus_px=1.0)
HARD = SceneStyle(noise_sigma=6.0, blur_px=6.0, glint=True, illumination_drift_per_s=0.6)


def steady(speed_mm_s: float, heading_deg: float = HEADING_DEG, start_px: tuple[float, float] = (420.0, 300.0)
           ) -> np.ndarray:
    return steady_poses(FRAMES, FPS, speed_mm_s, PX_PER_MM, start_px=start_px, heading_rad=math.radians(heading_deg))


VIDEOS = {
    "clean": (CLEAN, steady(20.0)),
    "noisy_blur": (NOISY_BLUR, steady(30.0)),
    "hard": (HARD, steady(25.0, -60.0, start_px=(420.0, 600.0))),
    "rest": (NOISY_BLUR, rest_poses(FRAMES, 640.37, 360.81, math.radians(HEADING_DEG))),
    "reversal": (SceneStyle(noise_sigma=6.0, blur_px=4.0), reversal_poses(REVERSAL_FRAMES, FPS, 20.0, 0.75, PX_PER_MM,
                                                                          heading_rad=math.radians(HEADING_DEG))),
}


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, np.ndarray]]:
    folder = tmp_path_factory.mktemp("accuracy")
    return {name: (write_synthetic_video(folder / f"{name}.avi", poses, FPS, style, "MJPG"), poses)
            for name, (style, poses) in VIDEOS.items()}


def options(**changes: object) -> TrackOptions:
    return TrackOptions(px_per_mm=PX_PER_MM, forward=HEADING_DEG, **changes)


@pytest.fixture(scope="module")
def analyzed(videos):  # type: ignore[no-untyped-def]
    """analyze_video with the default options for a named video, computed once per module."""
    cache = {}

    def get(name: str):  # type: ignore[no-untyped-def]
        if name not in cache:
            cache[name] = analyze_video(videos[name][0], options())
        return cache[name]
    return get


def test_clean_video_is_tracked_to_two_hundredths_of_a_pixel(videos, analyzed) -> None:  # type: ignore[no-untyped-def]
    poses = videos["clean"][1]
    result = analyzed("clean")
    assert result.summary.frames_found == FRAMES
    assert rms(position_errors(result.track, poses)) <= 0.02


@pytest.mark.parametrize("method", ["centroid", "template"])
def test_noise_and_blur_stay_under_a_tenth_of_a_pixel(videos, analyzed, method: str) -> None:  # type: ignore[no-untyped-def]
    path, poses = videos["noisy_blur"]
    result = analyzed("noisy_blur") if method == "centroid" else analyze_video(path, options(method=method))
    assert result.summary.frames_found == FRAMES
    assert rms(position_errors(result.track, poses)) <= 0.1
    assert result.track["quality"].between(0, 1).all()


def test_drift_and_glint_lose_no_frames(videos) -> None:  # type: ignore[no-untyped-def]
    path, poses = videos["hard"]
    result = analyze_video(path, TrackOptions(px_per_mm=PX_PER_MM, forward=-60.0))
    assert result.summary.frames_found == FRAMES and result.summary.reacquisitions == 0
    assert rms(position_errors(result.track, poses)) <= 0.1
    assert result.summary.speed_mm_s == pytest.approx(25.0, rel=0.005)


def test_steady_speed_within_half_a_percent(analyzed) -> None:  # type: ignore[no-untyped-def]
    for name, speed in (("clean", 20.0), ("noisy_blur", 30.0)):
        summary = analyzed(name).summary
        assert summary.speed_mm_s == pytest.approx(speed, rel=0.005)
        assert summary.speed_se_mm_s < 0.05 * abs(summary.speed_mm_s - speed) + 0.05
        assert summary.direction == "forward"
        assert summary.paper_speed_mm_s == pytest.approx(speed, rel=0.01)
        assert summary.path_length_mm == pytest.approx(speed * (FRAMES - 1) / FPS, rel=0.01)


def test_spurious_speed_at_rest_is_below_half_a_mm_per_s(analyzed) -> None:  # type: ignore[no-untyped-def]
    summary = analyzed("rest").summary
    assert summary.frames_found == FRAMES
    assert abs(summary.speed_mm_s) <= 0.5
    assert summary.direction == "stationary"
    assert summary.paper_speed_mm_s > abs(summary.speed_mm_s)  # |dp|/dt is biased upward by jitter


def test_reversal_has_the_right_sign(videos, analyzed) -> None:  # type: ignore[no-untyped-def]
    path, poses = videos["reversal"]
    before = analyze_video(path, options(window=(0.0, 0.6))).summary
    after = analyze_video(path, options(window=(0.9, 1.5))).summary
    assert before.direction == "forward" and before.speed_mm_s == pytest.approx(20.0, rel=0.02)
    assert after.direction == "backward" and after.speed_mm_s == pytest.approx(-20.0, rel=0.02)
    track = analyzed("reversal").track
    velocity = signed_velocity(track["t_s"], along_axis(track["x_mm"], track["y_mm"], HEADING_DEG))
    truth = np.gradient(along_axis(poses[:, 0], poses[:, 1], HEADING_DEG) / PX_PER_MM) * FPS
    clear = np.isfinite(velocity) & (np.abs(truth) > 3.0)
    assert clear.sum() > 60 and (np.sign(velocity[clear]) == np.sign(truth[clear])).all()


def test_dark_dot_on_bright_body() -> None:
    poses = steady_poses(30, FPS, 20.0, PX_PER_MM, start_px=(100.0, 120.0))
    frames = [255 - f for f in render_frames(poses, small_style(noise_sigma=6.0, blur_px=4.0))]
    tracker = DotTracker(TrackOptions(polarity="dark"))
    fixes = [tracker.update(frame) for frame in frames]
    assert all(fix.found for fix in fixes)
    errors = [math.hypot(f.x - x, f.y - y) for f, (x, y, _) in zip(fixes, poses)]
    assert rms(np.array(errors)) <= 0.1


def test_twelve_bit_photron_recording(tmp_path: Path) -> None:
    poses = steady_poses(30, FPS, 20.0, PX_PER_MM, start_px=(100.0, 120.0))
    frames = np.stack(render_frames(poses, small_style(noise_sigma=3.0))).astype(np.uint16) * 16
    header = write_photron(tmp_path, frames, 12, fps=FPS, header=".cihx")
    result = analyze_video(header, TrackOptions(px_per_mm=PX_PER_MM))
    assert result.summary.frames_found == 30 and result.summary.fps == FPS
    assert rms(position_errors(result.track, poses)) <= 0.03
    assert result.summary.speed_mm_s == pytest.approx(20.0, rel=0.005)
