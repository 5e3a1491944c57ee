"""Adaptive sweeps (issue 27): the planner is a pure function, every round is journaled before it runs, a session
killed mid-refinement resumes to the same plan and result, and limits are checked for every step it may add."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from runner_helpers import journal_lines, labrig_cmd

from labrig.adaptive_plan import PLAN_JOURNAL, read_rounds, session_steps
from labrig.analysis.adaptive import AdaptiveSettings, coarse_pass, lattice, next_round
from labrig.analysis.compare import aggregate_repeats
from labrig.bench_file import load_bench
from labrig.cli.main import run
from labrig.errors import SessionError
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.session.store import Session
from labrig.sweep import create_session, tracking_options

#: A short adaptive sweep around the 60deg robot's forward peak: 3 coarse frequencies, then rounds of 2, 7 at most.
SHORT = ["--robot", "60deg", "--start", "29k", "--stop", "33k", "--step", "2k", "--adaptive", "--budget", "7",
         "--batch", "2", "--repeats", "2", "--settle", "0.1s", "--record", "0.4s"]
SIM_TOML = (Path(__file__).parents[1] / "labrig" / "bench_files" / "sim.toml").read_text()


def lorentz_curve(freqs: np.ndarray, f0: float = 31_230.0, repeats: int = 3, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = [{"run": r, "freq_hz": f, "speed_mm_s": 25 / (1 + ((f - f0) / 400) ** 2) + 0.2 * rng.standard_normal()}
            for r in range(1, repeats + 1) for f in freqs]
    return pd.DataFrame(rows)


# ---- the planner -----------------------------------------------------------------------------------------
def test_planner_is_a_pure_function_of_the_data_and_seed() -> None:
    settings = AdaptiveSettings(budget=20, batch=4)
    placed = [p.freq_hz for p in coarse_pass(25e3, 37e3, 2e3)]
    curve = aggregate_repeats(lorentz_curve(np.array(placed)))
    first = next_round(settings, 25e3, 37e3, placed, curve, 1, seed=3)
    again = next_round(settings, 25e3, 37e3, list(placed), aggregate_repeats(lorentz_curve(np.array(placed))), 1,
                       seed=3)
    assert first == again and 0 < len(first) <= 4
    assert first[0].rule == "forward-peak" and 30e3 < first[0].freq_hz < 32.5e3


def test_refinement_finds_an_off_grid_peak_within_the_budget_on_the_lattice() -> None:
    settings = AdaptiveSettings(budget=16, batch=3, min_step_hz=100.0)
    placed = [p.freq_hz for p in coarse_pass(25e3, 37e3, 2e3)]
    rules = {f: "coarse" for f in placed}
    number = 1
    while True:
        curve = aggregate_repeats(lorentz_curve(np.array(placed), seed=number))
        chosen = next_round(settings, 25e3, 37e3, placed, curve, number)
        if not chosen:
            break
        placed += [p.freq_hz for p in chosen]
        rules.update({p.freq_hz: p.rule for p in chosen})
        number += 1
    allowed = set(lattice(25e3, 37e3, settings).tolist())
    assert len(placed) == len(set(placed)) <= 16
    assert set(placed) <= allowed
    gaps = np.diff(np.sort(placed))
    assert gaps.min() >= settings.quantum_hz - 1e-6
    near = np.sort([f for f in placed if abs(f - 31_230.0) < 600])
    assert near.size >= 4 and np.diff(near).max() <= 400  # the peak is resolved
    assert "forward-peak" in rules.values()


def test_no_round_once_the_budget_is_spent() -> None:
    settings = AdaptiveSettings(budget=7)
    placed = [p.freq_hz for p in coarse_pass(25e3, 37e3, 2e3)]
    curve = aggregate_repeats(lorentz_curve(np.array(placed)))
    assert next_round(settings, 25e3, 37e3, placed, curve, 1) == []


def test_a_coarse_pass_larger_than_the_budget_is_refused(tmp_path, capsys) -> None:  # noqa: ANN001
    assert run(["run-sweep", *SHORT[:6], "--step", "0.5k", "--adaptive", "--budget", "5", "--dry-run",
                "--sessions-dir", str(tmp_path)]) == 2
    assert "more than the budget of 5" in capsys.readouterr().err


# ---- limits, before anything is switched on --------------------------------------------------------------
def _bench_file(tmp_path: Path, max_current_a: float) -> Path:
    path = tmp_path / "tight.toml"
    path.write_text(SIM_TOML.replace("max_current_a_peak = 0.5", f"max_current_a_peak = {max_current_a}"))
    return path


def test_added_steps_that_would_break_a_limit_are_refused_before_anything_is_on(tmp_path, capsys) -> None:  # noqa: ANN001
    """At 75 V into 4.7 nF the current is 44.3 mA at 20 kHz and 45.4 mA at 20.5 kHz: with a 45-mA rating the
    fixed 10-20 kHz grid (step 2k) is fine, but an adaptive plan over 10-20.5 kHz may add steps up to 20.5 kHz."""
    bench = _bench_file(tmp_path, 0.045)
    common = ["--robot", "60deg", "--bench", str(bench), "--start", "10k", "--stop", "20.5k", "--step", "2k",
              "--sessions-dir", str(tmp_path / "sessions"), "--repeats", "1"]
    assert run(["run-sweep", *common, "--dry-run"]) == 0
    capsys.readouterr()
    assert run(["run-sweep", *common, "--adaptive", "--budget", "10"]) == 2
    err = capsys.readouterr().err
    assert "adaptive plan may place steps anywhere in 10000-20500 Hz" in err and "A peak rating" in err
    assert not (tmp_path / "sessions").exists() or not any((tmp_path / "sessions").iterdir())  # no session made


def test_the_runner_itself_checks_every_step_an_adaptive_plan_may_add(tmp_path, capsys) -> None:  # noqa: ANN001
    """Not only run-sweep: a session whose stored bench cannot drive the whole adaptive range (made here without
    the CLI's check) is refused by resume before the bench is opened; nothing is planned or recorded."""
    bench_path = _bench_file(tmp_path, 0.045)
    profile = load_robot("60deg")
    plan = SweepPlan(start_hz=10e3, stop_hz=20.5e3, step_hz=2e3, repeats=1, settle_s=0.1, record_s=0.4,
                     adaptive=AdaptiveSettings(budget=10))
    bench = load_bench(str(bench_path))
    session = create_session(tmp_path / "sessions", "60deg", profile, bench, plan, tracking_options(bench),
                             bench_source=str(bench_path))
    assert run(["resume", str(session.path)]) == 2
    assert "adaptive plan may place steps anywhere in 10000-20500 Hz" in capsys.readouterr().err
    assert session.steps() == [] and not (session.path / PLAN_JOURNAL).exists()  # nothing ran, nothing planned
    assert not (session.path / "protocol.log").exists()  # the bench was never opened


def test_a_plan_journal_line_off_the_plan_is_damage(tmp_path) -> None:  # noqa: ANN001
    plan = SweepPlan(start_hz=29e3, stop_hz=33e3, step_hz=2e3, repeats=1, adaptive=AdaptiveSettings(budget=7))
    (tmp_path / PLAN_JOURNAL).write_text(
        '{"round":0,"placements":[{"freq_hz":29000.0,"rule":"coarse"},{"freq_hz":31000.0,"rule":"coarse"},'
        '{"freq_hz":33000.0,"rule":"coarse"}]}\n{"round":1,"placements":[{"freq_hz":31012.5,"rule":"model"}]}\n'
        '{"round":2,"placements":[{"freq_hz":31')  # a torn last line is skipped; the off-lattice line is not
    with pytest.raises(SessionError, match="line 2: 31012.5 Hz is not a frequency this plan may place"):
        read_rounds(tmp_path, plan)
    (tmp_path / PLAN_JOURNAL).write_text(
        '{"round":0,"placements":[{"freq_hz":29000.0,"rule":"coarse"}]}\n{"round":1,"placements":[{"freq_hz":31')
    assert [r.round for r in read_rounds(tmp_path, plan)] == [0]
    assert [s.freq_hz for s in session_steps(tmp_path, plan)] == [29000.0]


# ---- a real run, killed mid-refinement -----------------------------------------------------------------------
def _rounds(folder: Path) -> list[list[tuple[float, str]]]:
    return [[(p["freq_hz"], p["rule"]) for p in json.loads(line)["placements"]]
            for line in (folder / PLAN_JOURNAL).read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:  # noqa: ANN001
    sessions = tmp_path_factory.mktemp("whole") / "sessions"
    assert run(["run-sweep", *SHORT, "--sessions-dir", str(sessions)]) == 0
    return next(sessions.iterdir())


def test_an_adaptive_run_journals_its_rounds_and_completes(uninterrupted) -> None:  # noqa: ANN001
    session = Session.open(uninterrupted)
    rounds = _rounds(uninterrupted)
    assert rounds[0] == [(29000.0, "coarse"), (31000.0, "coarse"), (33000.0, "coarse")]
    assert len(rounds) >= 2 and sum(len(r) for r in rounds) <= 7
    assert session.manifest.status == "complete"
    steps = session.steps()
    assert len(steps) == 2 * sum(len(r) for r in rounds)  # every placed frequency in both repeats
    events = [json.loads(line) for line in (uninterrupted / "events.jsonl").read_text().splitlines()]
    planned = [e for e in events if e["kind"] == "steps_planned"]
    assert [e["round"] for e in planned] == list(range(1, len(rounds)))
    first_added = rounds[1][0][0]  # the round is announced before its first step starts
    start = next(i for i, e in enumerate(events) if e["kind"] == "step_started" and e["freq_hz"] == first_added)
    assert events.index(planned[0]) < start


def test_sigkill_mid_refinement_then_resume_gives_the_same_plan_and_result(uninterrupted, tmp_path) -> None:  # noqa: ANN001
    sessions = tmp_path / "sessions"
    proc = subprocess.Popen(labrig_cmd("run-sweep", *SHORT, "--sessions-dir", str(sessions)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 400
    try:
        while True:  # round 1 journaled and one of its steps recorded: mid-refinement
            plan_lines = [p for p in sessions.glob(f"*/{PLAN_JOURNAL}")]
            if plan_lines and len(plan_lines[0].read_text().splitlines()) >= 2 and journal_lines(sessions) >= 7:
                break
            if proc.poll() is not None:
                pytest.fail(f"run-sweep ended before it was killed: {proc.stderr.read().decode()[-2000:]}")
            if time.monotonic() > deadline:
                pytest.fail("run-sweep made no progress")
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        if proc.stderr:
            proc.stderr.close()
    folder = next(sessions.iterdir())
    killed = Session.open(folder)
    assert killed.manifest.status == "running"
    assert len(killed.steps()) < len(Session.open(uninterrupted).steps())
    done = subprocess.run(labrig_cmd("resume", str(folder)), capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    assert _rounds(folder) == _rounds(uninterrupted)  # the same decisions
    resumed, whole = Session.open(folder), Session.open(uninterrupted)
    assert resumed.manifest.status == "complete"
    assert sorted(r.step_id for r in resumed.steps()) == sorted(r.step_id for r in whole.steps())
    a = resumed.speeds().set_index("step_id")["speed_mm_s"]
    b = whole.speeds().set_index("step_id")["speed_mm_s"]
    assert np.allclose(a.sort_index(), b.sort_index(), atol=0.05)  # the same robot, re-filmed: tracking noise only
    assert run(["sessions", "show", str(folder), "--json"]) == 0


def test_live_page_and_report_show_the_points_where_they_were_placed(uninterrupted, tmp_path) -> None:  # noqa: ANN001
    from labrig.live.folder import SessionFolder
    from labrig.report.build import build_report

    state = SessionFolder(uninterrupted).state()
    rules = {round(p["freq_hz"], 3): p["rule"] for p in state["points"]}
    placed = {f: rule for r in _rounds(uninterrupted) for f, rule in r}
    assert rules == placed  # every point at its own frequency, with the rule that placed it
    assert state["planned"] == []  # complete: nothing decided is left unmeasured
    assert state["peaks"]["forward_peak"]["freq_hz"] > 29e3 and state["plan"]["adaptive"]["budget"] == 7
    html = build_report([Session.open(uninterrupted)], out=tmp_path / "report.html").read_text()
    assert "Peak estimates between grid points" in html and "frequencies placed by rule: coarse 3" in html


def test_the_model_guided_rule_fits_kappa_and_places_a_point() -> None:
    """The kappa fit behind the "model" rule runs with the fit's current options (a failure would only be logged)."""
    from labrig.adaptive_plan import kappa_guess
    from labrig.analysis.fit import model_speeds_mm_s

    profile = load_robot("60deg")
    amplitude = profile.amplitude_for(75.0)
    truth = profile.params.model_copy(update={"kappa": profile.params.kappa * 0.8})
    freqs = np.arange(20e3, 50e3 + 1, 2e3)
    speeds = model_speeds_mm_s(truth, amplitude, freqs)
    rng = np.random.default_rng(0)
    table = pd.DataFrame([{"run": r, "freq_hz": f, "speed_mm_s": v + 0.2 * rng.standard_normal()}
                          for r in (1, 2) for f, v in zip(freqs, speeds, strict=True)])
    curve = aggregate_repeats(table)
    predictor = kappa_guess(profile.params, amplitude)(curve)
    assert predictor is not None
    chosen = next_round(AdaptiveSettings(budget=40, batch=8), 20e3, 50e3, list(freqs), curve, 1,
                        model=kappa_guess(profile.params, amplitude))
    assert "model" in {p.rule for p in chosen}
