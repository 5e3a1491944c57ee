"""Issue 29: frame times come from the recording whenever it has them, a given --fps is checked against them,
and frames missing from the recording (numbering gaps) are timed by their numbers and listed, never lost silently.

Every video is rendered here: the simulator's robot (dot radius 8 px) with sensor noise, at 320 x 240 (timing does
not depend on the frame size).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from video_fixtures import FPS, small_style, write_cih

from labrig.analysis.tracking import TrackOptions, analyze_video
from labrig.analysis.video import VideoError, open_video
from labrig.drivers.sim.synthvideo import steady_poses, write_synthetic_video, write_timestamps_sidecar

SPEED_MM_S = 6.0
PX_PER_MM = 10.0
POSES = steady_poses(68, FPS, SPEED_MM_S, PX_PER_MM, start_px=(80.0, 120.0))
STYLE = small_style(noise_sigma=4.0)
EVERY_7TH = [n for n in range(len(POSES)) if n % 7 == 6]


def sequence_with_gaps(tmp_path: Path, keep_sidecar: bool = False) -> Path:
    """A PNG sequence with every 7th frame deleted (frame_000006.png, ...), as a camera that dropped them saves it."""
    folder = write_synthetic_video(tmp_path / "seq", POSES, FPS, STYLE, "png-seq")
    files = sorted(folder.glob("*.png"))
    assert len(files) == len(POSES) and files[6].name.endswith("000006.png")
    for number in EVERY_7TH:
        files[number].unlink()
    sidecar = Path(f"{folder}.timestamps.csv")
    if keep_sidecar:  # the camera's sidecar for the frames it kept: their true times
        kept = [n for n in range(len(POSES)) if n not in EVERY_7TH]
        write_timestamps_sidecar(folder, np.array(kept) / FPS)
    else:
        sidecar.unlink()
    return folder


def test_every_7th_frame_missing_with_fps_is_timed_from_the_numbers(tmp_path: Path) -> None:
    folder = sequence_with_gaps(tmp_path)
    result = analyze_video(folder, TrackOptions(px_per_mm=PX_PER_MM, fps=60.0))
    summary = result.summary
    # index / fps would compress time by 6/7: +16.7 % speed, with no warning (the old reader)
    assert summary.speed_mm_s == pytest.approx(SPEED_MM_S, rel=0.003)
    assert abs(summary.speed_mm_s - SPEED_MM_S) <= 3 * summary.speed_se_mm_s
    assert summary.frames_missing == EVERY_7TH and summary.frames_missing_count == len(EVERY_7TH)
    assert summary.timestamps_from == "frame number / fps (given)"
    assert any(f"{len(EVERY_7TH)} frame(s) missing" in w for w in summary.warnings)
    assert result.track["frame"].tolist() == [n for n in range(len(POSES)) if n not in EVERY_7TH]
    assert np.allclose(result.track["t_s"], result.track["frame"] / FPS)


def test_gaps_in_the_sidecar_times_are_listed_and_the_speed_is_right(tmp_path: Path) -> None:
    folder = sequence_with_gaps(tmp_path, keep_sidecar=True)
    for fps in (None, 60.0):  # the sidecar's own times, and a --fps that agrees with them
        summary = analyze_video(folder, TrackOptions(px_per_mm=PX_PER_MM, fps=fps)).summary
        assert summary.speed_mm_s == pytest.approx(SPEED_MM_S, rel=0.003)
        assert summary.frames_missing == EVERY_7TH
        assert summary.timestamps_from.startswith("timestamps sidecar")
    assert "agrees with the given 60 fps" in summary.timestamps_from


def test_sidecar_missing_rows_of_a_container_become_missing_frame_numbers(tmp_path: Path) -> None:
    kept = [n for n in range(len(POSES)) if n not in EVERY_7TH]
    video = write_synthetic_video(tmp_path / "dropped.avi", POSES[kept], FPS, STYLE, "raw")
    write_timestamps_sidecar(video, np.array(kept) / FPS)  # what a camera that dropped frames writes
    summary = analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM)).summary
    assert summary.speed_mm_s == pytest.approx(SPEED_MM_S, rel=0.003)
    assert summary.frames_missing == EVERY_7TH


def test_a_given_fps_that_disagrees_with_the_sidecar_is_an_error_naming_both(tmp_path: Path) -> None:
    folder = sequence_with_gaps(tmp_path, keep_sidecar=True)
    with pytest.raises(VideoError, match=r"--fps 50 disagrees with the timestamps sidecar .* \(60 fps\)") as caught:
        open_video(folder, fps=50.0)
    assert "\n" not in str(caught.value)


def test_a_given_fps_that_disagrees_with_a_photron_header_is_an_error(tmp_path: Path) -> None:
    folder = write_synthetic_video(tmp_path / "seq", POSES[:4], FPS, STYLE, "tif-seq")
    Path(f"{folder}.timestamps.csv").unlink()
    write_cih(folder / "rec.cih", 320, 240, 4, 8, 125.0, file_format="TIFF")
    with pytest.raises(VideoError, match=r"--fps 60 disagrees with the Photron header .*\(125 fps\)"):
        open_video(folder, fps=60.0)
    with open_video(folder, fps=125.0) as source:
        assert "agrees with the Photron header" in source.timestamps_from


def test_a_given_fps_replacing_a_containers_rate_is_flagged(tmp_path: Path) -> None:
    video = write_synthetic_video(tmp_path / "playback.avi", POSES[:20], 30.0, STYLE, "raw")  # a 30-fps export
    summary = analyze_video(video, TrackOptions(px_per_mm=PX_PER_MM, fps=60.0)).summary
    assert summary.fps == 60.0 and any("replaces the 30 fps" in w for w in summary.warnings)


def test_a_sidecar_that_hides_a_numbering_gap_is_an_error(tmp_path: Path) -> None:
    folder = sequence_with_gaps(tmp_path, keep_sidecar=True)
    write_timestamps_sidecar(folder, np.arange(len(POSES) - len(EVERY_7TH)) / FPS)  # nominal, as if no gap
    with pytest.raises(VideoError, match="1 frame\\(s\\) missing after frame_000005.png .* fix or delete the sidecar"):
        open_video(folder)


def test_track_json_says_where_times_came_from_and_which_frames_are_missing(tmp_path: Path, labrig,  # noqa: ANN001
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    folder = sequence_with_gaps(tmp_path)
    code = labrig(["track", str(folder), "--fps", "60", "--px-per-mm", "10", "--json",
                   "--out", str(tmp_path / "t.csv")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert summary["timestamps_from"] == "frame number / fps (given)" and summary["frames_missing"] == EVERY_7TH
    write_timestamps_sidecar(folder, np.array([n for n in range(len(POSES)) if n not in EVERY_7TH]) / FPS)
    code = labrig(["track", str(folder), "--fps", "50", "--px-per-mm", "10", "--out", str(tmp_path / "t.csv")])
    printed = capsys.readouterr()
    message = " ".join(printed.err.split())
    assert code == 2 and "--fps 50 disagrees with the timestamps sidecar" in message and "(60 fps)" in message
    assert "Traceback" not in printed.err
