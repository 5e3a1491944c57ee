"""Peak estimates between grid points: recovery of known peaks, honest standard errors (coverage), edge cases."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from labrig.analysis.compare import aggregate_repeats
from labrig.analysis.peaks import PeakOptions, estimate_peak, find_peaks, peaks_summary

TRUE_F0 = 31_050.0
WIDTH = 400.0  # half width at half maximum, Hz
HEIGHT = 30.0


def lorentzian(f: np.ndarray, f0: float = TRUE_F0, height: float = HEIGHT, hwhm: float = WIDTH) -> np.ndarray:
    return height / (1 + ((f - f0) / hwhm) ** 2)


def parabola(f: np.ndarray, f0: float = TRUE_F0, height: float = HEIGHT) -> np.ndarray:
    return height * (1 - ((f - f0) / 1500.0) ** 2)


def table(freqs: np.ndarray, truth: np.ndarray, repeats: int, sigma: float, rng: np.random.Generator) -> pd.DataFrame:
    rows = [{"run": run, "freq_hz": f, "speed_mm_s": v + sigma * rng.standard_normal()}
            for run in range(1, repeats + 1) for f, v in zip(freqs, truth, strict=True)]
    return pd.DataFrame(rows)


def uneven_grid(rng: np.random.Generator, lo: float, hi: float, n: int) -> np.ndarray:
    """Frequencies that are nowhere evenly spaced (a coarse pass plus refinement, say)."""
    return np.unique(np.round(np.sort(rng.uniform(lo, hi, n)), 3))


def test_recovers_a_lorentzian_peak_between_points_on_an_uneven_grid() -> None:
    rng = np.random.default_rng(3)
    freqs = np.array([29_000, 30_000, 30_600, 30_850, 31_000, 31_180, 31_400, 32_000, 33_000], float)
    curve = aggregate_repeats(table(freqs, lorentzian(freqs), 3, 0.3, rng))
    peak = find_peaks(curve).forward
    assert peak is not None and peak.method == "lorentzian"
    assert abs(peak.freq_hz - TRUE_F0) < 3 * peak.freq_se_hz
    assert peak.freq_se_hz < 30  # dense points at the top pin it down
    assert abs(peak.speed_mm_s - HEIGHT) < 3 * peak.speed_se_mm_s
    assert find_peaks(curve).backward is None  # nothing moves backward


def test_backward_peak_is_signed_and_found_beside_a_forward_one() -> None:
    rng = np.random.default_rng(4)
    freqs = np.linspace(20_000, 80_000, 121)
    truth = lorentzian(freqs) - 6 * (1 / (1 + ((freqs - 70_321.0) / 900) ** 2))
    curve = aggregate_repeats(table(freqs, truth, 3, 0.2, rng))
    peaks = find_peaks(curve)
    assert peaks.forward is not None and peaks.backward is not None
    assert peaks.backward.speed_mm_s < 0
    assert abs(peaks.backward.freq_hz - 70_321.0) < 4 * peaks.backward.freq_se_hz + 1
    summary = peaks_summary(peaks)
    assert set(summary) == {"forward_peak", "backward_peak"}
    assert {"freq_hz", "freq_se_hz", "speed_mm_s", "speed_se_mm_s"} <= set(summary["backward_peak"])


@pytest.mark.parametrize(("shape", "method"), [(lorentzian, "lorentzian"), (parabola, "parabola")])
def test_two_sigma_holds_the_true_peak_about_95_percent_of_the_time(shape, method) -> None:  # noqa: ANN001
    """Coverage over many seeds, on random uneven grids, with 3 repeats whose scatter the estimator must use."""
    inside_f = inside_v = trials = 0
    for seed in range(400):
        rng = np.random.default_rng(seed)
        f0 = TRUE_F0 + rng.uniform(-200, 200)
        freqs = np.concatenate([np.arange(25_000, 37_001, 1000.0), uneven_grid(rng, f0 - 600, f0 + 600, 6)])
        freqs = np.unique(np.round(freqs, 3))
        curve = aggregate_repeats(table(freqs, shape(freqs, f0), 3, 0.6, rng))
        peak = find_peaks(curve, PeakOptions(method=method)).forward  # type: ignore[arg-type]
        assert peak is not None
        assert peak.method == method
        trials += 1
        inside_f += abs(peak.freq_hz - f0) <= 2 * peak.freq_se_hz
        inside_v += abs(peak.speed_mm_s - HEIGHT) <= 2 * peak.speed_se_mm_s
    assert 0.90 <= inside_f / trials <= 0.99, inside_f / trials
    assert 0.90 <= inside_v / trials <= 0.99, inside_v / trials


def test_single_repeat_uses_the_curves_own_scatter() -> None:
    rng = np.random.default_rng(5)
    freqs = np.arange(28_000, 34_001, 100.0)
    curve = aggregate_repeats(table(freqs, lorentzian(freqs), 1, 0.3, rng))
    peak = find_peaks(curve).forward
    assert peak is not None and peak.freq_se_hz > 0
    assert abs(peak.freq_hz - TRUE_F0) < 4 * peak.freq_se_hz


def test_no_significant_peak_is_none() -> None:
    rng = np.random.default_rng(6)
    freqs = np.arange(10_000, 20_001, 1000.0)
    curve = aggregate_repeats(table(freqs, np.zeros(freqs.size), 3, 0.3, rng))
    peaks = find_peaks(curve)
    assert peaks.forward is None and peaks.backward is None
    assert peaks_summary(peaks) == {"forward_peak": None, "backward_peak": None}


def test_a_peak_at_the_end_of_the_range_falls_back_to_the_grid_point() -> None:
    freqs = np.array([10_000, 11_000, 12_000, 13_000], float)
    values = np.array([20.0, 15.0, 8.0, 2.0])
    peak = estimate_peak(freqs, values, np.full(4, 0.2), 10_000, "forward")
    assert peak.method == "grid" and peak.freq_hz == 10_000
    assert peak.freq_se_hz == pytest.approx(1000 / np.sqrt(12))


def test_a_lost_step_is_left_out_and_points_need_not_be_sorted() -> None:
    freqs = np.array([31_500, 30_500, 31_000, 30_800, 31_200, 32_000], float)
    values = lorentzian(freqs)
    values[-1] = np.nan
    peak = estimate_peak(freqs, values, np.full(freqs.size, 0.1), 31_000, "forward")
    assert peak.method == "lorentzian"
    assert peak.freq_hz == pytest.approx(TRUE_F0, abs=1.0)


def test_weak_neighbours_use_the_parabola() -> None:
    freqs = np.array([30_000, 31_000, 32_000], float)
    values = np.array([0.4, 10.0, 0.2])
    peak = estimate_peak(freqs, values, np.full(3, 0.3), 31_000, "forward")
    assert peak.method == "parabola" and 30_500 < peak.freq_hz < 31_500
    assert peak.spacing_hz == 1000
