"""The newcomer's second run (issue 32): nonsense refused with exit 2, messages that point the right way, and a
Ctrl-C line for the long commands. Each case failed before: it exited 0, or named the wrong fix."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import psutil
import pytest

from labrig.cli.main import run
from tests.runner_helpers import labrig_cmd


def _dot_video(path: Path, frames: int = 30, size: tuple[int, int] = (320, 240)) -> Path:
    """A small MJPG video of a dark dot moving right on a bright floor."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 60, size, False)
    for i in range(frames):
        frame = np.full((size[1], size[0]), 200, np.uint8)
        cv2.circle(frame, (100 + i, 120), 8, 30, -1)
        writer.write(frame)
    writer.release()
    return path


# ---- item 2: exit 0 on nonsense ---------------------------------------------------------------------------------
def test_a_step_wider_than_the_range_is_refused_by_predict(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["predict", "--robot", "60deg", "--step", "1M"]) == 2
    err = capsys.readouterr().err
    assert "wider than the range" in err and "--step" in err and "Traceback" not in err


def test_a_step_wider_than_the_range_is_refused_by_run_sweep(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    code = run(["run-sweep", "--robot", "60deg", "--start", "30k", "--stop", "31k", "--step", "5k", "--dry-run",
                "--sessions-dir", str(tmp_path)])
    assert code == 2
    assert "only 30000 Hz would be planned" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_a_start_equal_to_stop_is_still_one_frequency(capsys: pytest.CaptureFixture[str]) -> None:
    from labrig.plan import SweepPlan, grid_problem

    assert grid_problem(35e3, 35e3, 1e3) is None
    assert SweepPlan(start_hz=30e3, stop_hz=31e3, step_hz=1e3).n_frequencies == 2


def test_kinetic_friction_above_static_is_warned_about(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["model", "info", "--robot", "60deg", "--set", "mu_k=0.5"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "mu_k 0.5 is above mu_s 0.36" in err
    assert len([line for line in err.splitlines() if "mu_k" in line]) == 1  # one line, not wrapped


@pytest.mark.parametrize("argv", [
    ["analyze", "nowhere", "--jobs", "0"],
    ["study", "--robot", "60deg", "--vary", "kappa=20:30:3", "--chunk", "0", "--out", "x.csv"],
])
def test_counts_below_one_are_refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert run(argv) == 2
    assert "greater than or equal to 1" in capsys.readouterr().err


def test_sessions_list_of_a_missing_folder_or_a_file_is_an_error(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["sessions", "list", "--sessions-dir", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert run(["sessions", "list", "--sessions-dir", str(a_file)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_sessions_list_with_no_default_folder_yet_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert run(["sessions", "list"]) == 0
    assert "no sessions yet" in capsys.readouterr().out


def test_track_without_a_speed_exits_2(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    video = _dot_video(tmp_path / "short.avi", frames=2)
    monkeypatch.chdir(tmp_path)
    assert run(["track", str(video), "--dark"]) == 2
    err = capsys.readouterr().err
    assert "no speed measured" in err and "Traceback" not in err


# ---- item 4: messages that point the wrong way ------------------------------------------------------------------
def test_emulate_with_a_bad_host_blames_the_host(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["emulate", "33220a", "--host", "999.1.1.1", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "--host" in err and "another --port" not in err


def test_bench_check_of_a_folder_says_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["bench", "check", "--bench", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "is a folder" in err and "no such file" not in err


def test_track_with_a_roi_off_the_frame_names_the_frame(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    video = _dot_video(tmp_path / "dot.avi")
    monkeypatch.chdir(tmp_path)
    assert run(["track", str(video), "--roi", "5000,5000,10,10"]) == 2
    err = capsys.readouterr().err
    assert "outside the 320×240 frame" in err and "seed point" not in err


def test_track_option_conflicts_use_the_options_names(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    video = _dot_video(tmp_path / "dot.avi")
    monkeypatch.chdir(tmp_path)
    assert run(["track", str(video), "--px-per-mm", "10", "--scale-points", "0,0,10,0,1"]) == 2
    err = capsys.readouterr().err
    assert "give --px-per-mm or --scale-points/--checkerboard, not both" in err and "invalid give" not in err
    assert run(["track", str(video), "--px-per-mm", "10", "--camera-height-mm", "5", "--dot-height-mm", "10"]) == 2
    assert "--dot-height-mm must be below --camera-height-mm" in capsys.readouterr().err


def test_study_vary_text_is_never_an_emoji(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["study", "--robot", "60deg", "--vary", "kappa=a:b:c", "--out", "x.csv"]) == 2
    err = capsys.readouterr().err
    assert "kappa=a:b:c" in err and "\N{NEGATIVE SQUARED LATIN CAPITAL LETTER B}" not in err
    assert "not a whole number" in err and "invalid literal" not in err


def test_ffmpeg_lines_do_not_leak_before_labrigs_own(tmp_path: Path) -> None:
    whole = _dot_video(tmp_path / "whole.avi", frames=30)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(whole.read_bytes()[: int(whole.stat().st_size * 0.87)])
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENCV_")}
    done = subprocess.run(labrig_cmd("track", str(cut), "--dark"), cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)
    assert "@ 0x" not in done.stderr and "[ WARN" not in done.stderr, done.stderr
    assert "truncated or corrupt" in done.stderr  # labrig's own summary of the damage


# ---- item 5: a Ctrl-C line for the long commands ------------------------------------------------------------------
def test_ctrl_c_on_predict_says_what_was_kept_within_seconds(tmp_path: Path) -> None:
    import threading

    proc = subprocess.Popen(labrig_cmd("predict", "--robot", "60deg", "--step", "10", "--out",
                                       str(tmp_path / "p.csv")),
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    said_at: list[float] = []
    lines: list[str] = []

    def read_stderr() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("interrupted:"):
                said_at.append(time.monotonic())

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        watched = psutil.Process(proc.pid)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:  # wait until the sweep computes (imports take ~2 s of CPU)
            time.sleep(0.2)
            if proc.poll() is not None:
                break
            times = watched.cpu_times()
            if times.user + times.system > 6.0:
                break
        assert proc.poll() is None, "predict ended before it could be interrupted"
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        took = time.monotonic() - sent
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = "".join(lines)
    assert proc.returncode == 130
    assert "interrupted: predict stopped; nothing was written" in err
    assert "Traceback" not in err
    assert said_at and said_at[0] - sent < 5, "the Ctrl-C line must come at once, not after the running chunks"
    assert took < 60, f"{took:.1f} s to stop"  # the running chunks (at most CHUNK_SIZE frequencies each) finish
    assert not (tmp_path / "p.csv").exists()


# ---- item 6: progress when the output is not a terminal ------------------------------------------------------------
def test_predict_shows_plain_progress_with_time_left_when_piped(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["predict", "--robot", "60deg", "--start", "30k", "--stop", "31k", "--step", "100"]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("sweeping 60deg:")]
    assert lines and lines[-1].startswith("sweeping 60deg: 11/11 (100 %)")
    assert all("s left" in line for line in lines[:-1])


def test_plain_progress_says_stages_and_is_quiet_on_a_terminal(capsys: pytest.CaptureFixture[str],
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from labrig.cli import common

    common.PlainProgress("reproducing the paper").say("sling examples")
    assert "reproducing the paper: sling examples (0 s)" in capsys.readouterr().out
    monkeypatch.setattr(type(common.console), "is_terminal", property(lambda self: True))
    quiet = common.PlainProgress("x", 10)
    quiet.update(10)
    quiet.say("y")
    assert capsys.readouterr().out == ""


# ---- item 7 (one --out rule): predict makes a missing output folder, as track, report, paper and study do ----------
def test_predict_out_makes_missing_folders(tmp_path: Path) -> None:
    out = tmp_path / "new" / "deeper" / "p.csv"
    assert run(["predict", "--robot", "60deg", "--start", "35k", "--stop", "35k", "--out", str(out)]) == 0
    assert out.is_file()
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    assert run(["predict", "--robot", "60deg", "--start", "35k", "--stop", "35k",
                "--out", str(blocker / "p.csv")]) == 2


# ---- the README's command lines parse ----------------------------------------------------------------------------
def _readme_commands() -> list[str]:
    import re

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    found = [span for span in re.findall(r"`(labrig [^`]+)`", text)]
    found += [line.split("bin/labrig", 1)[1].strip() and "labrig " + line.split("bin/labrig", 1)[1].strip()
              for line in text.splitlines() if "bin/labrig " in line]
    return sorted(set(found))


def _words(command: str) -> list[str]:
    """A README command as words: optional brackets dropped, the first of `a|b` alternatives taken."""
    import re

    command = command.replace("\\|", "|")
    command = re.sub(r"\[([^\[\]]*)\]", r" \1 ", command)
    command = re.sub(r"\[([^\[\]]*)\]", r" \1 ", command)  # nested brackets
    words = []
    for word in command.replace("[", " ").replace("]", " ").split():
        words.append(word.split("|")[0] if "|" in word and not word.startswith("|") else word)
    return [w for w in words if w not in ("|", "...")]


def test_every_readme_command_names_real_commands_and_options() -> None:
    import typer

    from labrig.cli import main as cli_main

    cli_main._register()
    root = typer.main.get_command(cli_main.app)
    commands = _readme_commands()
    assert len(commands) > 25
    wrong = []
    for command in commands:
        words = _words(command)[1:]
        node = root  # typer's own click classes: walk by their `commands`, not by isinstance
        while words and words[0] in getattr(node, "commands", {}):
            node = node.commands[words.pop(0)]
        names = {opt for param in node.params for opt in (*param.opts, *param.secondary_opts)} | {"--help"}
        if hasattr(node, "commands"):
            names |= {"--version"}
        options = [w.split("=")[0] for w in words if w.startswith("--")]
        unknown = [o for o in options if o not in names]
        if unknown:
            wrong.append(f"`{command[:60]}…` names {unknown}, which `labrig {node.name}` does not take")
    assert not wrong, "README: " + "; ".join(wrong)


# ---- item 3: a direction is named only where the sign says so and the speed is significant --------------------------
def test_live_model_bands_follow_the_reports_rule() -> None:
    from labrig.live.folder import regions

    freqs = [float(f) for f in np.arange(20e3, 100e3 + 1, 250.0)]
    speeds = [38.0 * np.exp(-(((f - 35e3) / 600.0) ** 2)) - 6.0 * np.exp(-(((f - 80e3) / 2e3) ** 2))
              - 1.2 * np.exp(-(((f - 31e3) / 300.0) ** 2)) for f in freqs]
    spans = regions(freqs, speeds)
    assert [s["direction"] for s in spans] == ["forward", "backward"]
    backward = spans[1]
    assert 75e3 < backward["from_hz"] < 80e3 < backward["to_hz"] < 85e3  # the real band, not the -1.2 dip at 31 kHz
    only_forward = [38.0 * np.exp(-(((f - 35e3) / 600.0) ** 2)) - 1.5 * np.exp(-(((f - 60e3) / 1e3) ** 2))
                    for f in freqs]
    assert [s["direction"] for s in regions(freqs, only_forward)] == ["forward"]


def test_study_maps_give_the_varied_parameters_units(tmp_path: Path) -> None:
    import pandas as pd

    from labrig import study_plot

    assert study_plot.axis_label("kappa") == "κ (N·m/rad)"
    assert "N·m·s/rad" in study_plot.axis_label("damping")
    labels: list[str] = []
    real = study_plot.__dict__.get("plot_study")
    summary = pd.DataFrame({"kappa": [20.0, 25.0, 30.0], "fwd_peak_hz": [30e3, 32e3, 34e3],
                            "fwd_peak_mm_s": [20.0, 25.0, 30.0], "bwd_peak_hz": [70e3, 75e3, 80e3],
                            "bwd_peak_mm_s": [-5.0, -6.0, -7.0]})
    from matplotlib.axes import Axes

    original = Axes.set_xlabel

    def spy(self, label, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        labels.append(str(label))
        return original(self, label, *args, **kwargs)

    Axes.set_xlabel = spy  # type: ignore[method-assign]
    try:
        assert real is not None
        real(summary, ["kappa"], tmp_path / "s.png", "study")
    finally:
        Axes.set_xlabel = original  # type: ignore[method-assign]
    assert labels and all(label == "κ (N·m/rad)" for label in labels)
    assert (tmp_path / "s.png").stat().st_size > 0


def test_sessions_show_names_no_backward_where_nothing_moves_backward(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A 30-34 kHz session of the 60deg robot moves forward only: it once printed "fastest backward: +1.11 mm/s"."""
    from tests.session_factory import make_session

    session = make_session(tmp_path, start_hz=30e3, stop_hz=34e3, kappa_factor=0.78, speed_gain=1.0)
    assert run(["sessions", "show", str(session.path)]) == 0
    out = capsys.readouterr().out
    fastest = [line for line in out.splitlines() if "forward" in line and ("fastest" in line or "significant" in line)]
    assert fastest and "no significant backward motion" in fastest[0], out
    assert "fastest backward: +" not in out
