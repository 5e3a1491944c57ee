"""The kappa (and amplitude) fit: its mechanics on an analytic stand-in model, and recovery on the real model."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from labrig.analysis.compare import aggregate_repeats
from labrig.analysis.errors import AnalysisError
from labrig.analysis.fit import FitOptions, fit_speed_curve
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
    assert result.dof == FREQS.size - 1 and len(result.profile) == FitOptions().grid_points
    assert not result.at_search_edge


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
