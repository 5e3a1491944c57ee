"""The kappa (and amplitude) fit: its mechanics on an analytic stand-in model, and recovery on the real model."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from labrig.analysis.compare import aggregate_repeats
from labrig.analysis.errors import AnalysisError
from labrig.analysis.fit import fit_speed_curve
from labrig.analysis.model import RobotParams

FREQS = np.arange(10e3, 100e3 + 1, 1e3)
NOMINAL = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
AMPLITUDE = 1e-8


def stand_in(params: RobotParams, amplitude: float, freqs: np.ndarray) -> np.ndarray:
    """Peaks whose frequencies scale with sqrt(kappa), heights with amplitude squared, like the real model."""
    shift = math.sqrt(params.kappa / NOMINAL.kappa)
    gain = (amplitude / AMPLITUDE) ** 2
    forward = 38.0 / (1 + ((freqs - 35e3 * shift) / 3e3) ** 2)
    backward = 14.0 / (1 + ((freqs - 76e3 * shift) / 2.5e3) ** 2)
    return gain * (forward - backward)


def measured(true_kappa: float, gain: float = 1.0, rel: float = 0.05, absolute: float = 0.3, repeats: int = 3,
             seed: int = 0) -> pd.DataFrame:
    true = gain * stand_in(NOMINAL.model_copy(update={"kappa": true_kappa}), AMPLITUDE, FREQS)
    rng = np.random.default_rng(seed)
    rows = []
    for run in range(1, repeats + 1):
        speed = true * (1 + rel * rng.standard_normal(FREQS.size)) + absolute * rng.standard_normal(FREQS.size)
        rows += [{"run": run, "freq_hz": f, "speed_mm_s": v} for f, v in zip(FREQS, speed)]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("factor", [0.7, 0.9, 1.0, 1.3])
def test_kappa_is_recovered_with_an_honest_uncertainty(factor: float) -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa * factor, seed=int(factor * 10)))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, predict=stand_in)
    assert result.kappa_ratio == pytest.approx(factor, rel=0.01)
    assert result.kappa_err is not None and 0 < result.kappa_err < 0.02 * result.kappa
    assert abs(result.kappa - factor * NOMINAL.kappa) < 4 * result.kappa_err
    assert result.fitted == ["kappa"] and result.amplitude_m == AMPLITUDE and result.amplitude_err_m is None
    assert result.dof == FREQS.size - 1 and len(result.profile) > 10
    assert not result.at_search_edge and result.uncertainty == "profile likelihood"


def test_a_kappa_beyond_the_search_range_is_reported_at_its_edge() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa * 3.0))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, predict=stand_in)
    assert result.at_search_edge and result.kappa_ratio == pytest.approx(2.0, rel=0.07)


def test_amplitude_is_fitted_when_asked() -> None:
    # Speeds are 0.81 x the nominal: with speed ∝ amplitude², the amplitude is 0.9 x the nominal.
    curve = aggregate_repeats(measured(NOMINAL.kappa * 0.9, gain=0.81, seed=4))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, fit=["kappa", "amplitude"], predict=stand_in)
    assert result.kappa_ratio == pytest.approx(0.9, rel=0.01)
    assert result.amplitude_m / AMPLITUDE == pytest.approx(0.9, rel=0.02)
    assert result.amplitude_err_m is not None and result.amplitude_err_m > 0
    assert result.dof == FREQS.size - 2


def test_a_model_that_misses_the_data_gets_inflated_errors() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa, gain=0.6, seed=1))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, predict=stand_in)
    assert result.chi2_reduced > 5 and result.error_scale == pytest.approx(math.sqrt(result.chi2_reduced))
    assert result.model_form_rejected and "does not fit" in result.verdict


def test_only_the_given_range_is_fitted() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa * 1.1, seed=2)).select(20e3, 50e3)
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, predict=stand_in)
    assert result.freq_lo_hz == 20e3 and result.freq_hi_hz == 50e3 and result.n_points == 31
    assert result.kappa_ratio == pytest.approx(1.1, rel=0.015)


def test_refuses_what_it_cannot_fit() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa))
    with pytest.raises(AnalysisError, match="cannot fit mass"):
        fit_speed_curve(curve, NOMINAL, AMPLITUDE, fit=["kappa", "mass"], predict=stand_in)
    with pytest.raises(AnalysisError, match="only 2 frequencies"):
        fit_speed_curve(curve.select(30e3, 31e3), NOMINAL, AMPLITUDE, predict=stand_in)


def test_one_repeat_uses_the_residual_scatter_and_covers_the_truth() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa * 0.9, repeats=1, seed=7))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, predict=stand_in)
    assert result.uncertainty == "residual scatter" and result.repeats == 1
    assert "residual scatter" in result.uncertainty_note and "1 repeat" in result.uncertainty_note
    assert result.kappa_err is not None and abs(result.kappa - 0.9 * NOMINAL.kappa) <= 3 * result.kappa_err
    assert result.kappa_err > 1e-4 * result.kappa  # not the tracking error's tiny bar


def test_a_parameter_the_data_cannot_see_is_undetermined() -> None:
    """The stand-in ignores mu_s: it is reported as undetermined, without an error bar."""
    curve = aggregate_repeats(measured(NOMINAL.kappa * 1.1, seed=3))
    result = fit_speed_curve(curve, NOMINAL, AMPLITUDE, fit=["kappa", "mu_s"], predict=stand_in)
    mu_s = result.estimate("mu_s")
    assert mu_s is not None and not mu_s.determined and mu_s.err is None
    kappa = result.estimate("kappa")
    assert kappa is not None and kappa.determined and kappa.value == pytest.approx(1.1 * NOMINAL.kappa, rel=0.02)
    assert len(result.correlation) == 2 and result.correlation[0][0] == 1.0
    assert result.uncertainty == "profile likelihood"


def test_nothing_to_fit_is_refused() -> None:
    curve = aggregate_repeats(measured(NOMINAL.kappa))
    with pytest.raises(AnalysisError, match="cannot fit nothing"):
        fit_speed_curve(curve, NOMINAL, AMPLITUDE, fit=[], predict=stand_in)


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "issue 36 follow-up: the nested fit freezes kappa's box at the first stage (damping and mu_k nominal), so a "
    "robot whose damping and mu_k differ much lands kappa in a wrong basin; kappa (+ amplitude) fits unaffected"))
def test_kappa_damping_and_mu_k_are_recovered_together_on_the_real_model() -> None:
    from labrig.analysis.fit import model_speeds_mm_s

    true = NOMINAL.model_copy(update={"kappa": NOMINAL.kappa * 0.9, "damping": 5e-6, "mu_k": NOMINAL.mu_k * 1.1})
    freqs = np.arange(18e3, 45e3 + 1, 1e3)
    speeds = model_speeds_mm_s(true, AMPLITUDE, freqs)
    rng = np.random.default_rng(1)
    rows = []
    for run in (1, 2, 3):
        noisy = speeds * (1 + 0.05 * rng.standard_normal(freqs.size)) + 0.3 * rng.standard_normal(freqs.size)
        rows += [{"run": run, "freq_hz": f, "speed_mm_s": v} for f, v in zip(freqs, noisy)]
    result = fit_speed_curve(aggregate_repeats(pd.DataFrame(rows)), NOMINAL, AMPLITUDE,
                             fit=["kappa", "damping", "mu_k"])
    for name in ("kappa", "damping", "mu_k"):
        estimate = result.estimate(name)
        assert estimate is not None and estimate.determined and estimate.err is not None
        assert abs(estimate.value - getattr(true, name)) <= 2 * estimate.err, (name, estimate)


def test_the_stated_uncertainty_covers_the_truth_over_many_seeded_sessions() -> None:
    """Issue 10 item 4: 30 simulated 3-repeat sessions (5 % + 0.3 mm/s scatter per repeat): kappa lies within
    1 sigma in at least 60 % of them, within 2 sigma in at least 90 %, and never beyond 2.5 sigma.

    With each point weighted by its own 3-repeat variance a seed lands at 3.1 sigma (and 2 sigma covers
    fewer): a point whose repeats agree by chance takes over the fit. The pooled scatter model fixes that."""
    true_kappa = 0.9 * NOMINAL.kappa
    pulls = []
    for seed in range(30):
        result = fit_speed_curve(aggregate_repeats(measured(true_kappa, seed=seed)), NOMINAL, AMPLITUDE,
                                 predict=stand_in)
        assert result.uncertainty == "profile likelihood" and result.kappa_err
        pulls.append(abs(result.kappa - true_kappa) / result.kappa_err)
    pulls = np.array(pulls)
    assert np.mean(pulls <= 1) >= 0.6 and np.mean(pulls <= 2) >= 0.9 and pulls.max() < 2.5, np.round(pulls, 2)


def test_pooled_weights_follow_the_scatter_model() -> None:
    """var(v) = a + b v² fitted over all frequencies: the weights track the true scatter of the mean."""
    from labrig.analysis.fit import _pooled_weights

    curve = aggregate_repeats(measured(NOMINAL.kappa, seed=3))
    true = stand_in(NOMINAL, AMPLITUDE, FREQS)
    weights = _pooled_weights(curve.mean_mm_s, curve.samples, curve.sem_mm_s)
    ideal = 3 / (0.3**2 + (0.05 * true) ** 2)
    assert np.all(np.isfinite(weights)) and np.all(np.abs(weights / ideal - 1) < 0.5)
