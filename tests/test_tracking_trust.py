"""Issue 11: never follow a glint, no pixel locking, a speed SE that covers the truth.

Every video here is made in the test from `tracking_scenes` (an area-integrated dot with exact sub-pixel
truth, drawn independently of the simulator's renderer); none is shipped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import typer
from tracking_scenes import Glint, TestScene, steady_track, write_video
from typer.testing import CliRunner

from labrig.analysis.tracking import AmbiguousDot, DotTracker, TrackOptions, analyze_video, write_step_files
from labrig.cli import track_cmds

FPS = 60.0
PX_PER_MM = 10.0


def track_frames(scene: TestScene, positions: np.ndarray, **options: object) -> tuple[list, np.ndarray]:
    tracker = DotTracker(TrackOptions(**options))
    fixes = [tracker.update(frame) for frame in scene.frames(positions)]
    errors = np.array([math.hypot(f.x - x, f.y - y) for f, (x, y) in zip(fixes, positions)])
    return fixes, errors


def phase_bias(scene: TestScene, repeats: int) -> float:
    """Largest |mean error| (px, x or y) over a sweep of the dot's sub-pixel phase in both axes."""
    worst = 0.0
    for phase in np.linspace(0.0, 1.0, 11)[:-1]:
        x, y = 150.0 + phase, 120.0 + (phase + 0.37) % 1.0
        tracker = DotTracker(TrackOptions())
        fixes = [tracker.update(scene.frame(x, y, i)) for i in range(repeats)]
        assert all(f.found for f in fixes)
        worst = max(worst, abs(np.mean([f.x for f in fixes]) - x), abs(np.mean([f.y for f in fixes]) - y))
    return worst


def test_no_pixel_locking_on_clean_frames() -> None:
    assert phase_bias(TestScene(noise_sigma=1.0, seed=1), 12) <= 0.01


def test_no_pixel_locking_on_mjpeg_quality_90() -> None:
    assert phase_bias(TestScene(noise_sigma=2.0, jpeg_quality=90, seed=2), 16) <= 0.03


def test_glint_two_pixels_from_the_dot_is_masked_or_the_frame_left_out() -> None:
    positions = steady_track(60, (120.3, 110.7), 0.5, 20.0)
    scene = TestScene(dot_radius=7.0, glints=(Glint(12.0, 0.0, 3.0, follows_dot=True),), seed=3)
    fixes, errors = track_frames(scene, positions)
    found = np.array([f.found for f in fixes])
    # Issue 29: the glint's mask and its mirror image are left out, so the frames are measured (they were dropped
    # as covered); the dot's edges along the glint are then out too, which scatters x more (0.05 px std here,
    # 0.01 without the glint), and the glint's light on the rim biases it by a constant 0.02-0.03 px.
    assert found.sum() >= 45
    assert errors[found].max() < 0.2  # the old tracker: RMS 0.40 px, max 2.2 px, every frame "ok"
    assert abs(np.mean([f.x - x for f, (x, _) in zip(fixes, positions, strict=True) if f.found])) < 0.04
    assert all(f.status == "covered" for f, ok in zip(fixes, found) if not ok)
    assert all(f.masked > 0 for f in fixes)


def test_glint_passing_over_the_dot_never_biases_a_found_frame() -> None:
    positions = steady_track(60, (120.3, 110.7), 0.5, 20.0)
    glint = Glint(-20.0, -1.0, 3.0, follows_dot=True, velocity=(0.7, 0.03))
    fixes, errors = track_frames(TestScene(dot_radius=7.0, glints=(glint,), seed=4), positions)
    found = np.array([f.found for f in fixes])
    assert errors[found].max() < 0.05  # the old tracker: 17 frames more than 3 px off, all "found"
    assert (~found).sum() >= 10 and {f.status for f, ok in zip(fixes, found) if not ok} == {"covered"}


def test_larger_brighter_glint_makes_the_start_ambiguous_and_a_seed_resolves_it() -> None:
    positions = steady_track(40, (120.3, 110.7), 0.5, 0.0)
    scene = TestScene(dot_radius=7.0, glints=(Glint(250.0, 60.0, 10.0),), seed=5)
    with pytest.raises(AmbiguousDot, match=r"--seed X,Y") as caught:
        track_frames(scene, positions)
    assert "\n" not in str(caught.value)
    fixes, errors = track_frames(scene, positions, seed=(120.0, 111.0))
    assert all(f.found for f in fixes) and errors.max() < 0.05


def test_a_bigger_blob_is_not_taken_for_the_dot_while_following() -> None:
    positions = steady_track(30, (120.3, 110.7), 0.5, 0.0)
    scene = TestScene(dot_radius=6.0, seed=6)
    frames = scene.frames(positions)
    big = TestScene(dot_radius=11.0, dot_level=250.0, seed=7)
    for i in range(15, 30):  # the dot turns into a larger, brighter blob: never the dot
        frames[i] = big.frame(*positions[i], i)
    tracker = DotTracker(TrackOptions())
    fixes = [tracker.update(frame) for frame in frames]
    assert all(f.found for f in fixes[:15]) and not any(f.found for f in fixes[15:])
    assert {f.status for f in fixes[15:]} <= {"not-the-dot", "covered", "not-found"}


def run_video(tmp_path: Path, name: str, scene: TestScene, speed_mm_s: float, frames: int,
              start: tuple[float, float] = (110.0, 120.0), quality: int | None = None):  # type: ignore[no-untyped-def]
    positions = steady_track(frames, start, speed_mm_s * PX_PER_MM / FPS)
    path = write_video(tmp_path / f"{name}.avi", scene.frames(positions), FPS, quality)
    return analyze_video(path, TrackOptions(px_per_mm=PX_PER_MM, forward="+x"))


def test_slow_robot_on_mjpeg_is_moving_with_an_honest_se(tmp_path: Path) -> None:
    result = run_video(tmp_path, "slow", TestScene(noise_sigma=2.0, seed=8), 0.05, 240, quality=90)
    summary = result.summary
    assert summary.direction == "forward"
    assert abs(summary.speed_mm_s - 0.05) <= 2 * summary.speed_se_mm_s
    assert summary.speed_se_bias_mm_s > 0 and summary.bias_floor_px == 0.03


def test_vignetting_error_is_within_its_se(tmp_path: Path) -> None:
    result = run_video(tmp_path, "vignetting", TestScene(noise_sigma=2.0, vignetting=0.5, seed=9), 5.0, 120,
                       start=(60.0, 150.0))
    assert abs(result.summary.speed_mm_s - 5.0) <= 2 * result.summary.speed_se_mm_s


def test_track_csv_json_and_overlay_carry_the_rejections(tmp_path: Path) -> None:
    positions = steady_track(40, (110.0, 110.7), 0.5)
    glint = Glint(-20.0, -1.0, 3.0, follows_dot=True, velocity=(0.7, 0.03))
    video = write_video(tmp_path / "glint.avi", TestScene(dot_radius=7.0, glints=(glint,), seed=10).frames(positions),
                        FPS)
    out, overlay = tmp_path / "glint.csv", tmp_path / "glint.png"
    app = typer.Typer(add_completion=False)

    @app.callback()
    def _root() -> None:
        """labrig (test)."""

    track_cmds.register(app)
    runner = CliRunner()
    text = runner.invoke(app, ["track", str(video), "--px-per-mm", "10", "--out", str(out), "--overlay",
                               str(overlay)])
    assert text.exit_code == 0, text.output
    assert "frames rejected (" in text.output and "covered" in text.output
    speed = text.output.split("±")[1].split("mm/s")[0].strip()
    assert len(speed.lstrip("0.")) == 2  # the SE to two significant figures
    lines = out.read_text().splitlines()
    assert lines[0].endswith("quality,status,flags") and any(",covered," in line for line in lines)
    assert overlay.stat().st_size > 1000
    result = runner.invoke(app, ["track", str(video), "--px-per-mm", "10", "--out", str(out), "--json"])
    summary = json.loads(result.output)
    assert summary["frames_rejected"] == summary["rejected"]["covered"] > 0
    assert summary["frames_rejected"] + summary["frames_found"] == summary["frames"]


def test_one_writer_makes_strict_json(tmp_path: Path) -> None:
    written = write_step_files(tmp_path, "s1", None, {"speed_mm_s": math.nan, "nested": [math.inf, 1.0]})
    assert written == {"speed_mm_s": None, "nested": [None, 1.0]}
    assert json.loads((tmp_path / "s1.json").read_text()) == written
    assert not (tmp_path / "s1.csv").exists()


SCENES = {
    "clean": (dict(noise_sigma=2.0), 2.0, None),
    "mjpeg slow": (dict(noise_sigma=2.0), 0.05, 90),
    "vignetting": (dict(noise_sigma=2.0, vignetting=0.5), 5.0, None),
    "glint nearby": (dict(noise_sigma=2.0, dot_radius=7.0, glints=(Glint(14.0, 0.0, 3.0, follows_dot=True),)), 2.0,
                     None),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCENES))
def test_speed_se_covers_the_truth_in_ninety_percent_of_runs(tmp_path: Path, name: str) -> None:
    style, speed, quality = SCENES[name]
    covered = []
    for run in range(20):
        scene = TestScene(seed=100 + run, **style)  # type: ignore[arg-type]
        start = (90.0 + 0.37 * run, 118.0 + 0.61 * run)
        result = run_video(tmp_path, f"{run}", scene, speed, 90, start=start, quality=quality)
        summary = result.summary
        covered.append(abs(summary.speed_mm_s - speed) <= 2 * summary.speed_se_mm_s)
    assert np.mean(covered) >= 0.9, covered


def test_ambiguous_start_is_one_line_and_exit_2_from_the_cli(tmp_path: Path, labrig,  # noqa: ANN001
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    positions = steady_track(20, (120.3, 110.7), 0.5)
    scene = TestScene(dot_radius=7.0, glints=(Glint(250.0, 60.0, 10.0),), seed=11)
    video = write_video(tmp_path / "two.avi", scene.frames(positions), FPS)
    code = labrig(["track", str(video), "--px-per-mm", "10", "--out", str(tmp_path / "t.csv")])
    printed = capsys.readouterr()
    assert code == 2
    message = " ".join(printed.err.split())
    assert "2 plausible dots" in message and "--seed X,Y" in message and "Traceback" not in printed.err
