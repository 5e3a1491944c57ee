"""Issue 11: the bench's expected dot position (`camera.expected_dot_px`) chooses between two plausible dots.

Without it, a video that starts with two plausible dots stops with one line asking for `--seed X,Y`; with it, the
dot nearest the expected position is followed, in the live analysis (the session's tracking options) and in
`labrig analyze` re-analysis (which reads the same options from the session's manifest). Videos are made here.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from tracking_scenes import Glint, TestScene, steady_track, write_video

from labrig.analysis.tracking import DotTracker, TrackOptions
from labrig.bench_file import load_bench
from labrig.errors import ConfigError
from labrig.integrity import verify_hash
from labrig.plan import SweepPlan
from labrig.reanalysis import track_video
from labrig.robot import load_robot
from labrig.session.store import Session
from labrig.sweep import create_session, tracking_options

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("tracking_bench_dot")

FPS = 60.0
PX_PER_MM = 10.0
SIM_TOML = (Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "sim.toml").read_text()
DOT_START = (120.3, 110.7)
GLINT = Glint(250.0, 60.0, 10.0)  # larger and brighter than the dot: the first candidate by integrated contrast
SPEED_MM_S = 3.0


def bench_file(tmp_path: Path, extra: str = "") -> Path:
    """The sim bench with `extra` lines added to its [camera] section."""
    path = tmp_path / "bench.toml"
    path.write_text(SIM_TOML.replace('forward = "+x"\n', f'forward = "+x"\n{extra}\n', 1), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def two_dot_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A raw 320 x 240 video of a dot moving at SPEED_MM_S with a larger, brighter static glint in view."""
    positions = steady_track(60, DOT_START, SPEED_MM_S * PX_PER_MM / FPS)
    scene = TestScene(dot_radius=7.0, glints=(GLINT,), seed=21)
    return write_video(tmp_path_factory.mktemp("two") / "two.avi", scene.frames(positions), FPS)


def test_expected_dot_px_is_validated_against_the_frame(tmp_path: Path) -> None:
    bench = load_bench(bench_file(tmp_path, "expected_dot_px = [120.0, 111.0]"))
    assert bench.camera.expected_dot_px == (120.0, 111.0)
    for bad in ("[1280.0, 10.0]", "[10.0, -1.0]", "[10.0, 720]"):
        with pytest.raises(ConfigError) as caught:
            load_bench(bench_file(tmp_path, f"expected_dot_px = {bad}"))
        message = str(caught.value)
        assert "camera.expected_dot_px" in message and "1280 x 720" in message and "\n" not in message
    with pytest.raises(ConfigError, match="expected_dot_px"):
        load_bench(bench_file(tmp_path, "expected_dot_px = [10.0]"))


def test_a_bench_without_it_is_stored_as_before() -> None:
    """Unset, the field is left out of the stored bench, so sessions made before it keep their plan hash."""
    bench = load_bench("sim")
    assert "expected_dot_px" not in bench.model_dump(mode="json")["camera"]
    assert "expected_dot_px" not in tracking_options(bench)


def test_without_it_two_plausible_dots_stop_the_step_with_one_line(two_dot_video: Path) -> None:
    step = track_video(str(two_dot_video), tracking_options(load_bench("sim")), "s1")
    reason = step.summary["lost_reason"]
    assert step.track is None and math.isnan(step.summary["speed_mm_s"])
    assert "2 plausible dots" in reason and "--seed X,Y" in reason and "\n" not in reason


def test_with_it_the_session_and_its_reanalysis_follow_the_dot(tmp_path: Path, two_dot_video: Path) -> None:
    bench = load_bench(bench_file(tmp_path, "expected_dot_px = [130.0, 100.0]"))
    plan = SweepPlan(start_hz=30e3, stop_hz=31e3, step_hz=1e3, repeats=1, settle_s=0.2, record_s=0.5)
    created = create_session(tmp_path / "sessions", "60deg", load_robot("60deg"), bench, plan,
                             tracking_options(bench))
    session = Session.open(created.path)  # what resume and `labrig analyze` read back
    manifest = session.manifest
    verify_hash(manifest.plan_sha256, manifest.plan, manifest.bench, session.path / "session.json")
    assert manifest.bench.camera.expected_dot_px == (130.0, 100.0)
    assert tuple(manifest.tracking["expected_dot_px"]) == (130.0, 100.0)
    step = track_video(str(two_dot_video), {**manifest.tracking, "px_per_mm": PX_PER_MM}, "s1")
    summary = step.summary
    assert step.track is not None and summary["frames_found"] == summary["frames"] == 60
    truth = steady_track(60, DOT_START, SPEED_MM_S * PX_PER_MM / FPS)
    error = np.hypot(step.track["x_px"] - truth[:, 0], step.track["y_px"] - truth[:, 1])
    assert error.max() < 0.1
    assert abs(summary["speed_mm_s"] - SPEED_MM_S) <= 3 * summary["speed_se_mm_s"]
    assert any("nearest the bench's expected dot position (130, 100)" in w for w in summary["warnings"])


def test_the_nearest_plausible_dot_is_taken_and_the_search_is_not_narrowed() -> None:
    """Near the glint it takes the glint (both are plausible; the bench says so); far from both, the nearer."""
    positions = steady_track(5, DOT_START, 0.5)
    scene = TestScene(dot_radius=7.0, glints=(GLINT,), seed=22)
    frame = scene.frames(positions)[0]
    at_glint = DotTracker(TrackOptions(expected_dot_px=(240.0, 70.0))).update(frame)
    assert at_glint.found and math.hypot(at_glint.x - GLINT.x, at_glint.y - GLINT.y) < 0.5
    far = DotTracker(TrackOptions(expected_dot_px=(10.0, 230.0))).update(frame)  # 100 px from the dot
    assert far.found and math.hypot(far.x - DOT_START[0], far.y - DOT_START[1]) < 0.1
    one_dot = TestScene(dot_radius=7.0, seed=23).frames(positions)[0]  # no rival: the position is not needed
    alone = DotTracker(TrackOptions(expected_dot_px=(300.0, 20.0))).update(one_dot)
    assert alone.found and math.hypot(alone.x - DOT_START[0], alone.y - DOT_START[1]) < 0.1


def test_a_non_finite_point_is_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        TrackOptions(expected_dot_px=(math.nan, 3.0))
