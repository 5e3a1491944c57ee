"""Speeds from trajectories, calibration from pixels to mm, and the tracking options that drive them."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from labrig.analysis import kinematics as k
from labrig.analysis.calibration import Calibration, CalibrationError
from labrig.analysis.tracking import TrackOptions
from labrig.analysis.tracking.heading import body_axis_deg
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle

DT = 1 / 60


def test_regression_slope_and_standard_error() -> None:
    t = np.arange(600) * DT
    exact = k.regression_speed(t, 3.0 + 12.5 * t)
    assert exact.speed == pytest.approx(12.5) and exact.se == pytest.approx(0.0, abs=1e-9)
    rng = np.random.default_rng(0)
    sigma, n = 0.005, 60
    t = np.arange(n) * DT
    slopes, ses = [], []
    for _ in range(400):
        fit = k.regression_speed(t, 7.0 * t + rng.normal(0, sigma, n))
        slopes.append(fit.speed)
        ses.append(fit.se)
    predicted = sigma * math.sqrt(12) / (DT * math.sqrt(n * (n * n - 1)))
    assert np.mean(slopes) == pytest.approx(7.0, abs=3 * predicted / 20)
    assert np.std(slopes) == pytest.approx(predicted, rel=0.15)
    assert np.median(ses) == pytest.approx(predicted, rel=0.15)


def test_autocorrelated_residuals_widen_the_error() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(300) * DT
    white = rng.normal(0, 0.01, 300)
    smooth = np.convolve(white, np.ones(8) / 8, mode="same") * math.sqrt(8)
    plain = k.regression_speed(t, white)
    correlated = k.regression_speed(t, smooth)
    assert correlated.lag1_autocorrelation > 0.7 and plain.lag1_autocorrelation < 0.2
    assert correlated.se / correlated.residual_sd > 2.5 * plain.se / plain.residual_sd
    assert k.regression_speed(t[:2], t[:2]) is None
    assert k.regression_speed(t, np.full(300, np.nan)) is None


def test_paper_speed_uses_only_consecutive_found_frames() -> None:
    frame = np.array([0, 1, 2, 3, 5, 6])
    t = frame * DT
    x = np.array([0.0, 1.0, 2.0, np.nan, 10.0, 11.0])
    y = np.zeros(6)
    assert k.paper_speed(frame, t, x, y) == pytest.approx(1.0 / DT)  # pairs 0-1, 1-2, 5-6; not across the gap
    assert k.path_length(x, y) == pytest.approx(11.0)  # the polyline bridges the gap
    assert k.paper_speed(frame[:1], t[:1], x[:1], y[:1]) is None


def test_signed_velocity_follows_a_reversal_and_skips_short_runs() -> None:
    t = np.arange(120) * DT
    s = 20.0 * np.sin(2 * math.pi * t / 2.0) / (2 * math.pi / 2.0)  # velocity 20 cos(pi t)
    s[60:63] = np.nan
    velocity = k.signed_velocity(t, s, window_s=0.1, order=3)
    truth = 20.0 * np.cos(math.pi * t)
    ok = np.isfinite(velocity)
    assert not ok[60:63].any() and ok.sum() > 100
    assert np.max(np.abs(velocity[ok] - truth[ok])) < 0.05
    assert np.isnan(k.signed_velocity(t[:4], s[:4])).all()


def test_axes_and_projection() -> None:
    assert [k.axis_angle_deg(a) for a in ("+x", "+y", "-x", "-y")] == [0.0, 90.0, 180.0, 270.0]
    assert k.axis_angle_deg("auto") is None and k.axis_angle_deg(-30.0) == 330.0
    assert k.along_axis(np.array([0.0, 3.0]), np.array([0.0, 4.0]), math.degrees(math.atan2(4, 3)))[1] == \
        pytest.approx(5.0)
    x = np.linspace(0, 10, 20)
    assert k.principal_axis_deg(x, 0.5 * x) == pytest.approx(math.degrees(math.atan(0.5)))
    assert k.orient_by_motion(26.565, np.arange(20.0), x[::-1], 0.5 * x[::-1]) == pytest.approx(206.565)


def test_summary_direction_and_window() -> None:
    t = np.arange(180) * DT
    frame = np.arange(180)
    s = np.where(t < 1.5, 10.0 * t, 15.0 - 10.0 * (t - 1.5))
    rng = np.random.default_rng(2)
    x, y = s + rng.normal(0, 0.003, 180), np.zeros(180)
    assert k.summarize_motion(frame, t, x, y, 0.0, window=(0.0, 1.4)).direction == "forward"
    assert k.summarize_motion(frame, t, x, y, 180.0, window=(0.0, 1.4)).direction == "backward"
    back = k.summarize_motion(frame, t, x, y, 0.0, window=(1.6, 3.0))
    assert back.direction == "backward" and back.speed == pytest.approx(-10.0, rel=0.01)
    still = k.summarize_motion(frame, t, rng.normal(0, 0.003, 180), y, 0.0)
    assert still.direction == "stationary" and abs(still.speed) < 0.5
    empty = k.summarize_motion(frame, t, np.full(180, np.nan), y, 0.0)
    assert empty.speed is None and empty.direction is None and empty.points == 0


def test_scale_and_two_point_calibrations() -> None:
    scale = Calibration.from_px_per_mm(10.0)
    x, y = scale.to_mm(np.array([100.0, np.nan]), np.array([50.0, 1.0]))
    assert x[0] == pytest.approx(10.0) and y[0] == pytest.approx(5.0) and math.isnan(x[1])
    assert scale.px_per_mm_at(640, 360) == pytest.approx(10.0)
    ruler = Calibration.from_two_points((100.0, 100.0), (100.0 + 300.0 * 0.6, 100.0 + 300.0 * 0.8), 25.0)
    assert ruler.px_per_mm_at(0, 0) == pytest.approx(12.0)
    for bad in (lambda: Calibration.from_two_points((1.0, 1.0), (1.2, 1.0), 5.0),
                lambda: Calibration.from_two_points((0.0, 0.0), (100.0, 0.0), 0.0),
                lambda: Calibration.from_px_per_mm(-1.0),
                lambda: Calibration.from_point_pairs(np.zeros((3, 2)), np.zeros((3, 2)))):
        with pytest.raises(CalibrationError):
            bad()


def test_homography_from_points_and_inverse() -> None:
    truth = np.array([[0.1, 0.01, -5.0], [-0.008, 0.11, 2.0], [1e-5, -2e-5, 1.0]])
    image = np.array([[100, 100], [1100, 120], [1150, 650], [90, 700], [600, 400]], np.float64)
    floor = cv2.perspectiveTransform(image.reshape(-1, 1, 2), truth).reshape(-1, 2)
    fitted = Calibration.from_point_pairs(image, floor)
    assert fitted.rms_mm < 1e-4
    x, y = fitted.to_mm(np.array([640.0]), np.array([360.0]))
    expected = cv2.perspectiveTransform(np.array([[[640.0, 360.0]]]), truth)[0, 0]
    assert (x[0], y[0]) == pytest.approx(tuple(expected), abs=1e-4)
    back = fitted.to_px(x, y)
    assert (back[0][0], back[1][0]) == pytest.approx((640.0, 360.0), abs=1e-6)
    floor_angle = fitted.direction_to_mm(640.0, 360.0, 20.0)
    assert fitted.image_angle_deg(640.0, 360.0, floor_angle) == pytest.approx(20.0, abs=1e-3)


def checkerboard_image(columns: int = 8, rows: int = 6, px_per_mm: float = 4.0, square_mm: float = 10.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """A tilted view of a checkerboard, and the board-mm -> image-px homography that made it."""
    side = int(square_mm * px_per_mm)
    board = np.kron((np.indices((rows + 2, columns + 2)).sum(axis=0) % 2), np.ones((side, side))) * 200 + 30
    board[:side, :] = board[-side:, :] = 230  # white margin around the squares
    board[:, :side] = board[:, -side:] = 230
    corners_px = np.float32([[0, 0], [board.shape[1], 0], [board.shape[1], board.shape[0]], [0, board.shape[0]]])
    view = np.float32([[300, 120], [1000, 160], [1060, 640], [240, 600]])
    warp = cv2.getPerspectiveTransform(corners_px, view)
    image = cv2.warpPerspective(board.astype(np.uint8), warp, (1280, 720), flags=cv2.INTER_LINEAR,
                                borderValue=230)
    mm_to_board = np.array([[px_per_mm, 0, side], [0, px_per_mm, side], [0, 0, 1]])  # inner corners start at side
    return image, warp @ mm_to_board


def test_checkerboard_homography_measures_true_distances() -> None:
    image, mm_to_px = checkerboard_image()
    calibration = Calibration.from_checkerboard(image, (7, 5), 10.0)
    assert calibration.rms_mm < 0.05
    board_points = np.array([[0.0, 0.0], [70.0, 0.0], [70.0, 50.0], [15.0, 35.0]])
    pixels = cv2.perspectiveTransform(board_points.reshape(-1, 1, 2), mm_to_px).reshape(-1, 2)
    x, y = calibration.to_mm(pixels[:, 0], pixels[:, 1])
    measured = np.hypot(np.diff(x), np.diff(y))
    true = np.hypot(*np.diff(board_points, axis=0).T)
    assert measured == pytest.approx(true, abs=0.1)
    with pytest.raises(CalibrationError, match="checkerboard"):
        Calibration.from_checkerboard(np.full((200, 200), 128, np.uint8), (7, 5), 10.0)


def test_height_correction_shrinks_by_lens_distance() -> None:
    floor = Calibration.from_px_per_mm(10.0)
    dot = floor.with_height_correction(camera_height_mm=300.0, dot_height_mm=5.0, nadir_mm=(64.0, 36.0))
    x, y = dot.to_mm(np.array([640.0, 1640.0]), np.array([360.0, 360.0]))
    assert (x[0], y[0]) == pytest.approx((64.0, 36.0))  # the point below the lens does not move
    assert x[1] - x[0] == pytest.approx(100.0 * 295.0 / 300.0)
    with pytest.raises(CalibrationError):
        floor.with_height_correction(5.0, 5.0)


def test_track_options_validate_and_resolve() -> None:
    assert TrackOptions(forward="x").forward == "+x" and TrackOptions(forward="-45").forward == 315.0
    assert TrackOptions(forward=90).forward == 90.0 and TrackOptions(forward="AUTO").forward == "auto"
    for bad in ({"forward": "sideways"}, {"px_per_mm": 10.0, "calibration": Calibration.from_px_per_mm(10.0)},
                {"window": (2.0, 1.0)}, {"roi": (0, 0, 4, 4)}, {"px_per_mm": -1.0},
                {"camera_height_mm": 5.0, "dot_height_mm": 6.0}):
        with pytest.raises(ValidationError):
            TrackOptions(**bad)
    corrected = TrackOptions(px_per_mm=10.0, camera_height_mm=500.0, dot_height_mm=5.0).resolved_calibration()
    assert corrected.px_per_mm_at(0, 0) == pytest.approx(10.0 * 500.0 / 495.0)
    assert TrackOptions().resolved_calibration() is None


@pytest.mark.parametrize("heading_deg", [0.0, 30.0, 100.0, 160.0])
def test_body_axis_from_the_rendered_robot(heading_deg: float) -> None:
    frame = SceneRenderer(SceneStyle(noise_sigma=6.0)).render(640.0, 360.0, math.radians(heading_deg))
    axis = body_axis_deg(frame, 640.0, 360.0, 8.0)
    assert abs((axis - heading_deg + 90.0) % 180.0 - 90.0) < 1.0
    round_body = SceneRenderer(SceneStyle(body_length_mm=8.0)).render(640.0, 360.0)
    assert body_axis_deg(round_body, 640.0, 360.0, 8.0) is None
