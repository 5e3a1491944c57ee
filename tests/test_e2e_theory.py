"""End to end through the real sim runner: `labrig fit` recovers the simulated robot's own kappa, and a report
of a 45deg and a 60deg session shows the forward peak moving with the leg angle."""

from __future__ import annotations

from importlib.resources import files

import pytest

from labrig.bench_file import load_bench
from labrig.cli.main import run
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.session.store import Session
from labrig.sweep import create_session, make_bench, predictions_table, run_session, tracking_options

SIM_TOML = files("labrig.bench_files").joinpath("sim.toml").read_text()
#: The sim bench with its bench-wide gap only: these tests set the robot's kappa themselves, so the shipped
#: paper-calibrated [sim.robots.*] overrides are cut off.
SIM_TOML_BENCH_WIDE = SIM_TOML.split("\n[sim.robots.")[0]


def _sim_session(tmp_path, robot, plan, kappa_factor=0.95, freq_shift_hz=200.0, name="bench.toml", extra="",
                 speed_gain=0.9):
    text = SIM_TOML_BENCH_WIDE.replace("kappa_factor = 0.95", f"kappa_factor = {kappa_factor}\n{extra}").replace(
        "freq_shift_hz = 200.0", f"freq_shift_hz = {freq_shift_hz}").replace(
        "speed_gain = 0.9", f"speed_gain = {speed_gain}")
    bench_file = tmp_path / name
    bench_file.write_text(text)
    bench = load_bench(bench_file)
    profile = load_robot(robot)
    session = create_session(tmp_path / "sessions", robot, profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    run_session(session, bench=make_bench(session.manifest, False), command="test")
    return session


@pytest.mark.slow
def test_fit_recovers_the_sim_robots_kappa(tmp_path, capsys):
    plan = SweepPlan(start_hz=26e3, stop_hz=40e3, step_hz=0.5e3, repeats=2, settle_s=0.1, record_s=0.5)
    session = _sim_session(tmp_path, "60deg", plan, kappa_factor=0.85, freq_shift_hz=0.0)
    assert run(["fit", str(session.path), "--param", "kappa,amplitude", "--name", "fit-kappa"]) == 0
    from labrig.report.session_fit import load_fits

    fits = load_fits(session)
    assert fits, "the fit was not stored"
    fitted = fits[-1][0].result
    true_kappa = 0.85 * load_robot("60deg").params.kappa
    assert abs(fitted.kappa / true_kappa - 1) < 0.05, (fitted.kappa, true_kappa)
    assert (session.path / "analyses" / "fit-kappa" / "fit.json").is_file()


@pytest.mark.slow
def test_report_of_45_and_60_degree_sessions_shows_the_peak_moving(tmp_path):
    plan = SweepPlan(start_hz=18e3, stop_hz=40e3, step_hz=2e3, repeats=1, settle_s=0.1, record_s=0.4)
    s60 = _sim_session(tmp_path, "60deg", plan, name="b60.toml")
    import time

    time.sleep(1.1)  # distinct session ids (one-second stamps)
    s45 = _sim_session(tmp_path, "45deg", plan, name="b45.toml")
    out = tmp_path / "report.html"
    assert run(["report", str(s60.path), str(s45.path), "--out", str(out), "--figures", str(tmp_path / "fig")]) == 0
    html = out.read_text()
    assert html.count("<img") + html.count("<svg") >= 2 and "http://" not in html.replace("http://www.w3.org", "")
    peaks = {}
    for session in (s60, s45):
        speeds = Session.open(session.path).speeds()
        peaks[session.manifest.robot_name] = speeds.loc[speeds["speed_mm_s"].idxmax(), "freq_hz"]
    assert peaks["45deg"] < peaks["60deg"] - 4e3, peaks
    assert any((tmp_path / "fig").glob("*.png")) and any((tmp_path / "fig").glob("*.svg"))


def _fit_line(out: str, label: str) -> str:
    return next(line for line in out.splitlines() if label in line)


@pytest.mark.slow
def test_one_repeat_fit_says_its_uncertainty_comes_from_the_residual_scatter(tmp_path, capsys):
    """Issue 12 item 1: one repeat, no scatter between repeats: the ± covers the sim robot's true kappa.

    The sim bench's reality gap includes a speed gain (0.9), which only the drive amplitude can absorb: fitted
    without it (the default parameters), kappa comes out 0.1 % low, a model-form bias no statistical ± covers."""
    import re

    plan = SweepPlan(start_hz=20e3, stop_hz=50e3, step_hz=1e3, repeats=1, settle_s=0.1, record_s=0.4)
    session = _sim_session(tmp_path, "60deg", plan, kappa_factor=0.9, freq_shift_hz=0.0)
    capsys.readouterr()
    assert run(["fit", str(session.path), "--param", "kappa,amplitude"]) == 0
    out = capsys.readouterr().out
    assert "residual scatter" in out and "1 repeat" in out
    found = re.search(r"κ \(N·m/rad\)\s*│?\s*([\d.]+) (?:± ([\d.]+)|-([\d.]+)/\+([\d.]+))", out)
    assert found is not None, out
    value = float(found.group(1))
    error = float(found.group(2)) if found.group(2) else max(float(found.group(3)), float(found.group(4)))
    true_kappa = 0.9 * load_robot("60deg").params.kappa
    assert abs(value - true_kappa) <= 2 * error, (value, error, true_kappa)
    assert error < 0.1 * true_kappa


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "issue 36 follow-up: the nested fit freezes kappa's box at the first stage (damping and mu_k nominal), so a "
    "robot whose damping and mu_k differ much lands kappa in a wrong basin; kappa (+ amplitude) fits unaffected"))
def test_fit_recovers_kappa_damping_and_mu_k_together(tmp_path, capsys):
    """Issue 10 item 4: a sim robot differing in kappa, damping and mu_k; each recovered within 2 sigma.

    The weights come from a scatter model pooled over the frequencies (analysis.fit._pooled_weights), not from
    each point's own 3-repeat variance, which let chance-agreeing points take over the fit (kappa then landed
    near 2.5 sigma here); the errors are profile-likelihood intervals (issue 36)."""
    plan = SweepPlan(start_hz=18e3, stop_hz=45e3, step_hz=1e3, repeats=3, settle_s=0.1, record_s=0.4)
    text_gap = {"kappa_factor": 0.9, "freq_shift_hz": 0.0}
    session = _sim_session(tmp_path, "60deg", plan, **text_gap, extra="damping = 5e-6\nmu_k_factor = 1.1\n",
                           speed_gain=1.0)
    assert run(["fit", str(session.path), "--param", "kappa,damping,mu_k"]) == 0
    out = capsys.readouterr().out
    words = " ".join(out.split())  # the console wraps long lines
    assert "profile likelihood" in words and "correlation" in words and "scan check" in words
    from labrig.report.session_fit import load_fits

    result = load_fits(session)[-1][0].result
    nominal = load_robot("60deg").params
    truth = {"kappa": 0.9 * nominal.kappa, "damping": 5e-6, "mu_k": 1.1 * nominal.mu_k}
    for name, true in truth.items():
        estimate = result.estimate(name)
        assert estimate is not None and estimate.determined and estimate.err is not None
        assert abs(estimate.value - true) <= 2 * estimate.err, (name, estimate, true)
