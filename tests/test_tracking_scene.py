"""The synthetic scene and video generator: ground truth is real, impairments behave, rendering is fast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.drivers.errors import DriverError
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle
from labrig.drivers.sim.synthvideo import (
    poses_from_speed,
    rest_poses,
    reversal_poses,
    steady_poses,
    write_synthetic_video,
)

PLAIN = dict(background_texture=0.0, grid_mm=0.0, specks=0)


def dot_centroid(frame: np.ndarray, x: float, y: float, body_level: float, radius: float = 14.0) -> tuple[float, float]:
    """Intensity-weighted centroid of (frame - body level) within `radius` of (x, y)."""
    ys, xs = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    weight = (frame.astype(float) - body_level) * (np.hypot(xs - x, ys - y) < radius)
    return float((weight * xs).sum() / weight.sum()), float((weight * ys).sum() / weight.sum())


@pytest.mark.parametrize("blur_px", [0.0, 7.0])
def test_dot_centre_is_exactly_the_pose(blur_px: float) -> None:
    renderer = SceneRenderer(SceneStyle(blur_px=blur_px, **PLAIN))
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, y, heading = 500 + rng.random() * 50, 300 + rng.random() * 50, rng.random() * 2 * math.pi
        velocity = (200 * math.cos(heading + 0.4), 200 * math.sin(heading + 0.4))
        frame = renderer.render(x, y, heading, 0.0, velocity)
        cx, cy = dot_centroid(frame, x, y, renderer.style.body_level, 14.0 + blur_px)
        assert math.hypot(cx - x, cy - y) < 0.004


def test_blur_streaks_along_the_motion() -> None:
    renderer = SceneRenderer(SceneStyle(blur_px=10.0, **PLAIN))
    frame = renderer.render(640.0, 360.0, 0.0, 0.0, (0.0, 300.0)).astype(float)
    row, column = frame[360, 620:661], frame[340:381, 640]
    assert (column > 60).sum() >= (row > 60).sum() + 8  # longer along y, the direction of motion


def test_noise_drift_and_glint() -> None:
    style = SceneStyle(noise_sigma=10.0, illumination_drift_per_s=0.2, illumination_drift_limit=0.3, glint=True,
                       **PLAIN)
    renderer = SceneRenderer(style)
    gains = [renderer.illumination_gain(t) for t in np.linspace(0, 10, 401)]
    assert gains[0] == 1.0 and max(gains) == pytest.approx(1.3) and min(gains) == pytest.approx(0.7)
    assert renderer.illumination_gain(0.5) == pytest.approx(1.1)
    a = renderer.render(640.0, 360.0).astype(float)
    b = renderer.render(640.0, 360.0).astype(float)
    assert np.std(a[:100, :100] - b[:100, :100]) == pytest.approx(10.0 * math.sqrt(2), rel=0.1)
    assert SceneRenderer(SceneStyle(glint=True, **PLAIN)).render(640.0, 360.0)[360 + 12, 640 + 30] == 255
    brighter = renderer.render(640.0, 360.0, t_s=1.5).astype(float)
    assert brighter[:100, :100].mean() == pytest.approx(1.3 * a[:100, :100].mean(), rel=0.02)


def test_same_seed_same_frames_and_robot_may_leave_the_frame() -> None:
    style = SceneStyle(noise_sigma=5.0, seed=7)
    a, b = SceneRenderer(style), SceneRenderer(style)
    assert np.array_equal(a.render(10.0, 10.0), b.render(10.0, 10.0))
    outside = a.render(-400.0, -400.0)
    assert outside.shape == (720, 1280)
    with pytest.raises(DriverError):
        a.render(float("nan"), 0.0)


def test_pose_helpers() -> None:
    steady = steady_poses(61, 60.0, 12.0, px_per_mm=10.0, start_px=(100.0, 200.0), heading_rad=math.pi / 2)
    assert steady[-1, 1] - steady[0, 1] == pytest.approx(120.0) and steady[-1, 0] == pytest.approx(100.0)
    reversal = reversal_poses(121, 60.0, 10.0, reverse_at_s=1.0, px_per_mm=10.0)
    step = np.diff(reversal[:, 0])
    assert (step[:50] > 0).all() and (step[-50:] < 0).all()
    assert reversal[:, 0].argmax() == pytest.approx(60, abs=1)
    assert np.ptp(rest_poses(10), axis=0).max() == 0.0
    ramp = poses_from_speed(lambda t: 10.0 * t, 61, 60.0, px_per_mm=10.0)
    assert ramp[-1, 0] - ramp[0, 0] == pytest.approx(50.0, rel=1e-3)  # integral of 10 t mm/s over 1 s, in px


def test_writer_rejects_bad_input(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(DriverError, match="N x 3"):
        write_synthetic_video(tmp_path / "a.avi", np.zeros((5, 2)), 60.0)
    with pytest.raises(DriverError, match="fps"):
        write_synthetic_video(tmp_path / "a.avi", rest_poses(3), 0.0)
    with pytest.raises(DriverError, match="codec"):
        write_synthetic_video(tmp_path / "a.avi", rest_poses(3), 60.0, codec="H265")  # type: ignore[arg-type]
