"""Issue 30 item 7: `labrig study` tells its size and time before it starts (refusing a huge one unless --yes),
shows chunked progress, stops within a second or two on Ctrl-C and leaves no worker behind after SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from runner_helpers import alive, children_of, labrig_cmd, wait_until

from labrig.cli.main import run
from labrig.study import StudySpec, Vary, default_chunk, estimate_study

BIG = ["--vary", "kappa=20:30:200", "--vary", "mu_k=0.1:0.3:50"]  # this machine's own process pool


def test_a_huge_study_is_estimated_and_refused_without_yes(tmp_path, capsys):
    argv = ["study", "--vary", "kappa=20:30:1000", "--vary", "mu_k=0.1:0.3:1000", "--out", str(tmp_path / "s.csv")]
    assert run(argv) == 2
    captured = capsys.readouterr()
    assert "1,000,000 parameter sets × 91 frequencies" in captured.out.replace("\n", " ")
    assert "--yes" in captured.err and len(captured.err.strip().splitlines()) == 1
    assert not (tmp_path / "s.csv.parts").exists()  # nothing started


def test_default_chunks_are_small_enough_to_show_progress():
    assert default_chunk(1_000_000, 91) == 2000 // 91
    assert default_chunk(100, 91) == 2  # 50 chunks, not 5
    spec = StudySpec(robot="60deg", vary=[Vary(name="kappa", values=[20.0 + i for i in range(100)])],
                     freq_hz=[30e3 + 1e3 * i for i in range(91)], volts=75.0)
    cost = estimate_study(spec, 2)
    assert cost.chunks == 50 and cost.points == 9100 and not cost.needs_confirmation


def _start(tmp_path: Path) -> subprocess.Popen:
    return subprocess.Popen(labrig_cmd("study", *BIG, "--out", str(tmp_path / "s.csv")), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def _computing(proc: subprocess.Popen, tmp_path: Path) -> list[int]:
    """Wait until chunks are being written (workers busy); returns the study's child processes."""
    wait_until(lambda: len(list((tmp_path / "s.csv.parts").glob("chunk-*.csv"))) >= 2, 300, "two chunks", proc)
    return children_of(proc.pid)


def _gone(pids: list[int]) -> bool:
    return not [pid for pid in pids if alive(pid)]


@pytest.mark.slow
def test_ctrl_c_stops_a_big_study_within_seconds_and_keeps_its_chunks(tmp_path):
    proc = _start(tmp_path)
    try:
        children = _computing(proc, tmp_path)
        assert children
        sent = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group
        out, err = proc.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    assert took < 3.0, took
    assert "interrupted (Ctrl-C)" in out and "run the same command again" in out and "Traceback" not in err
    wait_until(lambda: _gone(children), 10, "the workers to end")
    assert list((tmp_path / "s.csv.parts").glob("chunk-*.csv"))  # finished chunks are kept for the restart


@pytest.mark.slow
def test_sigterm_leaves_no_worker_behind(tmp_path):
    proc = _start(tmp_path)
    try:
        children = _computing(proc, tmp_path)
        assert children
        proc.send_signal(signal.SIGTERM)  # to the study alone, as `kill PID` does
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted (SIGTERM)" in out and "Traceback" not in err
    wait_until(lambda: _gone(children), 5, "no child of the study left")


@pytest.mark.slow
def test_sigkill_leaves_no_worker_behind(tmp_path):
    proc = _start(tmp_path)
    try:
        children = _computing(proc, tmp_path)
        assert children
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    wait_until(lambda: _gone(children), 10, "the workers to die with their parent")
