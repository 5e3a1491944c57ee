"""The fit on the real model's rough chi² surface: it finds its minimum, nested fits never rise, the shipped
(calibrated, not exact-form) sim bench is said not to fit. Data come from the sim robot of a bench file with a
known truth (exact form: `sim-exact`), through the same speed function and scatter a sim session records."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from labrig.analysis.compare import SpeedCurve, aggregate_repeats
from labrig.analysis.fit import FitResult, fit_speed_curve
from labrig.bench_file import load_bench
from labrig.cli.sweep_cmds import seeded_bench
from labrig.robot import load_robot
from labrig.simworld.robot import SimRobot

VOLTS = 75.0
PROFILE = load_robot("60deg")
AMPLITUDE = PROFILE.amplitude_for(VOLTS)


def sim_curve(bench: str, seed: int, freqs: np.ndarray, repeats: int = 3) -> tuple[SpeedCurve, dict[str, float]]:
    gap = seeded_bench(load_bench(bench), seed).sim
    assert gap is not None
    robot = SimRobot(PROFILE.params, PROFILE.drive_amplitude_per_volt, gap, PROFILE.name)
    rows = [{"run": r, "freq_hz": f, "speed_mm_s": robot.speed_mm_s(float(f), VOLTS, r)}
            for r in range(1, repeats + 1) for f in freqs]
    return aggregate_repeats(pd.DataFrame(rows)), {"kappa": robot.true_params.kappa, "amplitude": AMPLITUDE}


@pytest.fixture(scope="module")
def exact() -> tuple[dict[str, float], FitResult, FitResult]:
    curve, truth = sim_curve("sim-exact", 11, np.arange(24e3, 44e3 + 1, 2e3))
    kappa = fit_speed_curve(curve, PROFILE.params, AMPLITUDE, fit=["kappa"], reference=truth)
    both = fit_speed_curve(curve, PROFILE.params, AMPLITUDE, fit=["kappa", "amplitude"], reference=truth)
    return truth, kappa, both


def test_no_scanned_point_beats_the_reported_optimum(exact: tuple[dict[str, float], FitResult, FitResult]) -> None:
    """The fit used to stop on the rough surface at chi² 107 with 45.9 at the truth (issue 36)."""
    _truth, kappa, both = exact
    for result in (kappa, both):
        assert result.scan_ok and result.chi2_scan_min is not None and result.chi2 <= result.chi2_scan_min
        assert result.scan_points >= 41 and result.profile
        assert all(point.chi2 >= result.chi2 - 1e-9 for point in result.profile)
        assert result.chi2_reference is not None and result.chi2 <= result.chi2_reference + 1e-9


def test_freeing_the_amplitude_never_raises_chi2(exact: tuple[dict[str, float], FitResult, FitResult]) -> None:
    """Two separate fits, as a user runs them: kappa + amplitude at or below kappa alone (it was 159.6 > 44.8)."""
    _truth, kappa, both = exact
    assert both.chi2 <= kappa.chi2 + 1e-9
    assert [n.fitted for n in both.nested] == [["kappa"], ["kappa", "amplitude"]]
    assert both.nested[0].chi2 <= kappa.chi2 + 1e-9 and both.chi2 <= both.nested[0].chi2 + 1e-9


def test_the_profile_interval_holds_the_truth_and_is_narrow(exact: tuple[dict[str, float], FitResult, FitResult]
                                                             ) -> None:
    truth, kappa, both = exact
    for result in (kappa, both):
        for e in result.estimates:
            assert e.determined and e.err_lo is not None and e.err_hi is not None and e.err is not None
            assert e.value - 3 * e.err_lo <= truth[e.name] <= e.value + 3 * e.err_hi, e
        assert result.uncertainty == "profile likelihood" and not result.model_form_rejected
    k = kappa.estimate("kappa")
    a = both.estimate("amplitude")
    assert k is not None and k.err is not None and k.err < 0.01 * k.value
    assert a is not None and a.err is not None and a.err < 0.1 * a.value  # 11 points here; 16 in the bench: < 5 %


def test_the_shipped_sim_bench_is_said_not_to_fit() -> None:
    """The calibrated 60deg sim robot (frequency map, backward gain) is not of the model's form: the fit says so
    in words instead of a precise-looking ±."""
    curve, _truth = sim_curve("sim", 2, np.arange(20e3, 90e3 + 1, 2e3))
    result = fit_speed_curve(curve, PROFILE.params, AMPLITUDE, fit=["kappa", "amplitude"])
    assert result.model_form_rejected and result.p_value is not None and result.p_value < 1e-3
    assert "the model form does not fit these data" in result.verdict
    assert result.scan_ok and result.chi2 <= result.nested[0].chi2
