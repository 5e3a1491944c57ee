"""`labrig track`: one-line and JSON summaries, the CSV and overlay it writes, and one-line errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest
from video_fixtures import FPS, small_style

from labrig.drivers.sim.synthvideo import rest_poses, steady_poses, write_synthetic_video

POSES = steady_poses(45, FPS, 20.0, 10.0, start_px=(100.0, 120.0))



@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_video(tmp_path_factory.mktemp("cli") / "run.avi", POSES, FPS,
                                 small_style(noise_sigma=4.0), "MJPG")


def test_track_prints_one_line_and_writes_csv_and_overlay(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out, overlay = tmp_path / "track.csv", tmp_path / "preview.png"
    code = labrig(["track", str(video), "--px-per-mm", "10", "--out", str(out), "--overlay", str(overlay)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    lines = printed.out.strip().splitlines()
    assert len(lines) == 1 and "mm/s forward" in lines[0] and "45/45 frames" in lines[0]
    assert float(re.search(r"([+-]\d+\.\d+) ± ", lines[0]).group(1)) == pytest.approx(20.0, rel=0.005)
    table = pd.read_csv(out)
    assert list(table.columns) == ["frame", "t_s", "x_px", "y_px", "x_mm", "y_mm", "found", "quality", "status",
                                   "flags"]
    assert len(table) == 45 and table["found"].eq(1).all()
    assert table["x_mm"].iloc[0] == pytest.approx(table["x_px"].iloc[0] / 10.0)
    assert overlay.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_json_summary_has_the_contract_fields(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    code = labrig(["track", str(video), "--px-per-mm", "10", "--json", "--out", str(tmp_path / "t.csv")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert summary["frames"] == 45 and summary["frames_found"] == 45
    assert summary["speed_mm_s"] == pytest.approx(20.0, rel=0.005) and 0 <= summary["speed_se_mm_s"] < 0.1
    assert summary["direction"] == "forward" and summary["lost_reason"] is None


def test_fps_and_forward_options_change_the_speed(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    labrig(["track", str(video), "--px-per-mm", "10", "--fps", "30", "--forward", "-x", "--json",
            "--out", str(tmp_path / "t.csv")])
    summary = json.loads(capsys.readouterr().out)
    assert summary["speed_mm_s"] == pytest.approx(-10.0, rel=0.005) and summary["direction"] == "backward"


def test_seed_selects_the_dot(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    code = labrig(["track", str(video), "--seed", "102,118", "--json", "--out", str(tmp_path / "t.csv")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["frames_found"] == 45 and summary["speed_mm_s"] is None
    assert summary["speed_px_s"] == pytest.approx(200.0, rel=0.005)


@pytest.mark.parametrize("args, message", [
    (["--seed", "1,2,3"], "cannot read --seed"),
    (["--forward", "sideways"], "invalid --forward"),
    (["--px-per-mm", "-3"], "invalid --px-per-mm"),
])
def test_bad_options_are_one_line_errors(labrig, video: Path, capsys, args: list[str], message: str) -> None:  # type: ignore[no-untyped-def]
    code = labrig(["track", str(video), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_not_a_video_is_a_one_line_error(labrig, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bogus = tmp_path / "notes.avi"
    bogus.write_text("hello\n" * 40)
    code = labrig(["track", str(bogus)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "not a video" in err and len(err.splitlines()) == 1


def test_no_dot_writes_the_trajectory_then_fails(labrig, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = write_synthetic_video(tmp_path / "floor.avi", rest_poses(10, -500.0, -500.0), FPS, small_style())
    out = tmp_path / "floor.csv"
    code = labrig(["track", str(path), "--px-per-mm", "10", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "no dot found" in err
    assert len(pd.read_csv(out)) == 10


def test_calibration_from_two_points_and_height_correction(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    # 500 px between the marks = 25 mm → 20 px/mm: the 20 mm/s robot (at 10 px/mm) reads 10 mm/s
    labrig(["track", str(video), "--scale-points", "100,50,600,50,25", "--json", "--out", str(tmp_path / "t.csv")])
    assert json.loads(capsys.readouterr().out)["speed_mm_s"] == pytest.approx(10.0, rel=0.005)
    # a dot 5 mm up, seen from 500 mm: everything it does is magnified by 500/495
    labrig(["track", str(video), "--px-per-mm", "10", "--camera-height-mm", "500", "--dot-height-mm", "5",
            "--json", "--out", str(tmp_path / "t.csv")])
    assert json.loads(capsys.readouterr().out)["speed_mm_s"] == pytest.approx(20.0 * 495 / 500, rel=0.005)


def test_checkerboard_calibration_from_an_image(labrig, video: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    import cv2
    from test_kinematics import checkerboard_image

    image, _ = checkerboard_image()
    board = tmp_path / "board.png"
    cv2.imwrite(str(board), image)
    code = labrig(["track", str(video), "--checkerboard", str(board), "--board", "7x5", "--square-mm", "10",
                   "--json", "--out", str(tmp_path / "t.csv")])
    assert code == 0 and json.loads(capsys.readouterr().out)["speed_mm_s"] is not None
    assert labrig(["track", str(video), "--checkerboard", str(board), "--out", str(tmp_path / "t.csv")]) == 2
    assert "--square-mm" in capsys.readouterr().err
