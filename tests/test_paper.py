"""Issue 16: `labrig paper` reproduces the paper's numbers (or says why not), and the sim robots behave like the
measured ones."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from labrig.bench_file import load_bench
from labrig.paper.calibration import calibrate
from labrig.paper.findings import load_findings
from labrig.paper.page import build_page, markdown, sim_curves
from labrig.paper.reproduction import ROBOTS, Reproduction, reproduce
from labrig.paper.theory import features, model_features
from labrig.robot import load_robot

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("paper")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper() -> Reproduction:
    return reproduce()


def _row(r: Reproduction, item_start: str):
    matches = [row for row in r.rows if row.item.startswith(item_start)]
    assert matches, f"no row {item_start!r}"
    return matches[0]


@pytest.mark.slow
def test_printed_resonances_match_to_the_printed_precision(paper):
    spec = paper.findings.resonance
    non, res = paper.resonance
    assert round(non.omega_y, 2) == spec.omega_y
    for run, printed in ((non, spec.nonresonant), (res, spec.resonant)):
        assert round(run.omega_yp, 2) == printed.omega_yp and round(run.omega_yn, 2) == printed.omega_yn
        assert round(run.omega_yp_exact, 2) != printed.omega_yp  # the exact linearisation differs, and says so
    assert all(row.status == "reproduced" for row in paper.rows if row.item.startswith(("omega_y", "omega_yp",
                                                                                         "omega_yn")))
    assert "rad/s" in _row(paper, "omega_yp").why


@pytest.mark.slow
def test_examples_go_the_papers_way(paper):
    assert paper.backward.speed < 0 < paper.forward.speed
    assert paper.forward.first_slip_s == 0.0  # slips at once
    assert paper.backward.first_slip_s > 0.5  # from equilibrium it sticks longer than the paper's 0.25 s ...
    deflection, t = paper.stick_start  # ... and the stated start gives about 0.25 s
    assert abs(t - paper.findings.example.initial_stick_s) < 0.05
    assert paper.stick_case.first_slip_s == pytest.approx(t, abs=1e-6) and paper.stick_case.speed < 0
    non, res = paper.resonance
    assert non.breakdown_s is None and non.y_bar_p <= non.y_min and non.y_max <= non.y_bar_n
    assert res.breakdown_s is not None and 5.0 < res.breakdown_s < 20.0


@pytest.mark.slow
def test_sling_cases_say_what_start_they_need(paper):
    fwd, bwd = paper.sling_equilibrium
    mu_s = paper.findings.example.mu_s
    assert fwd.first_slip_s is None and bwd.first_slip_s is None  # from equilibrium: a wobble, never a sling
    assert fwd.stick_ratio < mu_s and bwd.stick_ratio < mu_s
    backward = paper.sling_starts[-1]
    assert backward is not None and backward[1].displacement < -0.1  # a stated start slings it backward
    for row in paper.rows:
        if row.section.startswith("sling") and row.status != "reproduced":
            assert row.why, row


@pytest.mark.slow
def test_every_row_that_differs_says_why(paper):
    assert len(paper.rows) >= 25
    for row in paper.rows:
        assert row.status in ("reproduced", "reproduced with a stated start", "differs", "not reproduced")
        if row.status != "reproduced":
            assert len(row.why) > 20, row


@pytest.mark.slow
def test_effective_kappa_puts_the_forward_peak_at_the_measured_frequency(paper):
    f = paper.findings
    for name in ROBOTS:
        cal = paper.calibrations[name]
        prof = load_robot(name)
        curve = model_features(prof.params.model_copy(update={"kappa": cal.kappa}),
                               prof.amplitude_for(f.experiment.volts), step_hz=1e3)
        assert abs(curve.forward_peak_hz - f.experiment.robots[name].forward_peak_hz) <= 1e3, name
    assert paper.calibrations["60deg"].kappa < load_robot("60deg").params.kappa < paper.calibrations["45deg"].kappa


def test_shipped_sim_calibration_matches_its_derivation():
    """The numbers in sim.toml are what labrig.paper.calibration derives (to their printed rounding)."""
    gap = load_bench("sim").sim
    f = load_findings()
    for name in ROBOTS:
        cal = calibrate(f, name)
        shipped = gap.robots[name]
        assert shipped.kappa_factor == pytest.approx(cal.kappa_factor, abs=1e-4)
        assert shipped.backward_gain == pytest.approx(cal.backward_gain, abs=1e-3)
        assert np.allclose(shipped.freq_map_hz, cal.freq_map_hz, atol=0.1)


def test_sim_robots_show_the_measured_peaks(tmp_path):
    """A sim sweep's truth on the 1-kHz grid: forward and backward peaks within ±1 kHz, forward about 5x backward."""
    f = load_findings()
    curves = sim_curves(f)
    for name in ROBOTS:
        freqs, speeds = curves[name]
        found = features(freqs, speeds)
        measured = f.experiment.robots[name]
        assert abs(found.forward_peak_hz - measured.forward_peak_hz) <= 1e3, (name, found.forward_peak_hz)
        assert abs(found.backward_peak_hz - measured.backward_hz) <= 1e3, (name, found.backward_peak_hz)
        assert found.ratio == pytest.approx(f.experiment.forward_to_backward, rel=0.25), (name, found.ratio)


def test_other_robots_keep_the_bench_wide_gap():
    gap = load_bench("sim").sim
    assert gap.for_robot("my-robot") == gap
    assert gap.for_robot("60deg").kappa_factor != gap.kappa_factor
    assert gap.model_frequency(30e3) == pytest.approx(30e3 - gap.freq_shift_hz)
    sixty = gap.for_robot("60deg")
    assert sixty.model_frequency(30e3) == pytest.approx(30e3) and sixty.model_frequency(75e3) < 75e3


@pytest.mark.slow
def test_docs_paper_md_is_current(paper):
    assert (REPO / "docs" / "paper.md").read_text() == markdown(paper), \
        "docs/paper.md is stale: regenerate it with `labrig paper --markdown docs/paper.md`"


def _chromium() -> str:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file():
            return candidate
    pytest.skip("headless Chromium not found (install Debian's package: apt-get install -y chromium)")


@pytest.mark.slow
def test_page_renders_in_headless_chromium(paper, tmp_path):
    from PIL import Image

    out = build_page(paper, tmp_path / "paper.html", tmp_path / "fig")
    text = out.read_text()
    assert "<script" not in text and "http://" not in text.replace("http://www.w3.org", "")
    assert text.count("<img") >= 6 and 'id="numbers"' in text and 'id="calibration"' in text
    assert len(list((tmp_path / "fig").glob("*.png"))) >= 6
    shot = tmp_path / "paper.png"
    command = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}",
               "--window-size=1280,6000", out.resolve().as_uri()]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    if not shot.is_file():
        pytest.skip(f"chromium could not run here (exit {done.returncode}: {done.stderr.strip()[-200:]})")
    image = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    rows_with_ink = (image.std(axis=2).max(axis=1) > 40).sum()  # coloured plot lines, not just black text
    assert rows_with_ink > 500, rows_with_ink


@pytest.mark.slow
def test_fit_of_a_sim_sweep_recovers_the_effective_kappa(tmp_path):
    """A real sim sweep of the calibrated 60deg robot around its forward peak; `labrig fit` finds the kappa that
    explains the measured 31 kHz peak, and its fitted model peaks within ±1 kHz of it."""
    from labrig.cli.main import run
    from labrig.plan import SweepPlan
    from labrig.report.session_fit import load_fits
    from labrig.robot import load_robot
    from labrig.sweep import create_session, make_bench, predictions_table, run_session, tracking_options

    f = load_findings()
    bench = load_bench("sim")
    prof = load_robot("60deg")
    plan = SweepPlan(start_hz=27e3, stop_hz=36e3, step_hz=0.5e3, repeats=2, settle_s=0.1, record_s=0.4)
    session = create_session(tmp_path / "sessions", "60deg", prof, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(prof, plan))
    run_session(session, bench=make_bench(session.manifest, False), command="test")
    assert run(["fit", str(session.path), "--param", "kappa,amplitude", "--name", "paper-fit"]) == 0
    fitted = load_fits(session)[-1][0].result
    effective = calibrate(f, "60deg").kappa
    assert fitted.kappa == pytest.approx(effective, rel=0.03), (fitted.kappa, effective)
    curve = model_features(prof.params.model_copy(update={"kappa": fitted.kappa}), prof.amplitude_for(75.0),
                           start_hz=20e3, stop_hz=45e3, step_hz=1e3)
    assert abs(curve.forward_peak_hz - f.experiment.robots["60deg"].forward_peak_hz) <= 1e3
