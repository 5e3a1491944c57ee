"""Aggregation of repeats, region/peak detection and residuals, on synthetic curves with known features."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig.analysis.compare import (
    RegionOptions,
    aggregate_repeats,
    compare_regions,
    curve_from_model,
    curve_residuals,
    detect_regions,
)
from labrig.analysis.errors import AnalysisError

FREQS = np.arange(10e3, 100e3 + 1, 1e3)


def _lorentz(f: np.ndarray, centre: float, width: float, height: float) -> np.ndarray:
    return height / (1.0 + ((f - centre) / width) ** 2)


def _true_curve(f: np.ndarray) -> np.ndarray:
    """A forward peak of 38 mm/s at 35 kHz and a backward dip of -14 mm/s at 76 kHz, like the 60deg robot."""
    return _lorentz(f, 35e3, 3e3, 38.0) - _lorentz(f, 76e3, 2.5e3, 14.0)


def _speeds(true: np.ndarray, repeats: int = 3, rel: float = 0.05, absolute: float = 0.3, seed: int = 0,
            freqs: np.ndarray = FREQS) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for run in range(1, repeats + 1):
        noisy = true * (1 + rel * rng.standard_normal(true.size)) + absolute * rng.standard_normal(true.size)
        rows += [{"run": run, "freq_hz": f, "speed_mm_s": v, "speed_se_mm_s": 0.05} for f, v in zip(freqs, noisy)]
    return pd.DataFrame(rows)


def test_aggregate_means_scatter_and_lost_steps() -> None:
    table = pd.DataFrame({"run": [1, 2, 3, 1, 2, 3], "freq_hz": [1e4, 1e4, 1e4, 2e4, 2e4, 2e4],
                          "speed_mm_s": [1.0, 2.0, 3.0, 5.0, np.nan, 7.0]})
    curve = aggregate_repeats(table)
    assert curve.freq_hz.tolist() == [1e4, 2e4]
    assert curve.mean_mm_s.tolist() == pytest.approx([2.0, 6.0])
    assert curve.std_mm_s.tolist() == pytest.approx([1.0, np.sqrt(2.0)])
    assert curve.n.tolist() == [3, 2]
    assert curve.samples.shape == (3, 2) and np.isnan(curve.samples[1, 1])


def test_effective_error_is_floored_by_the_sweeps_typical_scatter() -> None:
    # Three identical repeats at 20 kHz must not look infinitely precise next to scattered neighbours.
    table = pd.DataFrame({"run": [1, 2, 3] * 3, "freq_hz": [1e4] * 3 + [2e4] * 3 + [3e4] * 3,
                          "speed_mm_s": [0.0, 1.0, 2.0, 4.0, 4.0, 4.0, 1.0, 2.0, 3.0]})
    curve = aggregate_repeats(table)
    assert curve.std_mm_s[1] == 0.0
    assert curve.sem_mm_s[1] == pytest.approx(1.0 / np.sqrt(3))


@pytest.mark.parametrize("table, words", [
    (pd.DataFrame({"freq_hz": [1.0], "speed_mm_s": [1.0]}), "lacks column(s) run"),
    (pd.DataFrame(columns=["run", "freq_hz", "speed_mm_s"]), "empty"),
])
def test_aggregate_rejects_unusable_tables_in_one_line(table: pd.DataFrame, words: str) -> None:
    with pytest.raises(AnalysisError, match=words.replace("(", r"\(").replace(")", r"\)")) as info:
        aggregate_repeats(table)
    assert "\n" not in str(info.value) and " — " in str(info.value)


def test_regions_of_a_noisy_two_band_curve() -> None:
    regions = detect_regions(aggregate_repeats(_speeds(_true_curve(FREQS), seed=3)))
    fwd, bwd, gap = regions.forward, regions.backward, regions.gap
    assert fwd is not None and bwd is not None and gap is not None
    assert abs(fwd.peak_hz - 35e3) <= 1e3 and fwd.peak_mm_s == pytest.approx(38.0, rel=0.1)
    assert abs(bwd.peak_hz - 76e3) <= 1e3 and bwd.peak_mm_s == pytest.approx(-14.0, rel=0.15)
    # 15 % of the peak is reached 7 kHz (forward) and 6 kHz (backward) either side of a Lorentzian of these widths.
    assert 26e3 <= fwd.lo_hz <= 30e3 and 40e3 <= fwd.hi_hz <= 44e3
    assert 68e3 <= bwd.lo_hz <= 72e3 and 80e3 <= bwd.hi_hz <= 84e3
    assert gap.lo_hz == fwd.hi_hz and gap.hi_hz == bwd.lo_hz and gap.max_abs_mm_s < 0.15 * 38
    assert 0 <= fwd.peak_hz_err <= 1.5e3 and fwd.peak_err_mm_s > 0


def test_noise_alone_gives_no_region() -> None:
    regions = detect_regions(aggregate_repeats(_speeds(np.zeros(FREQS.size), absolute=0.3, seed=5)))
    assert regions.forward is None and regions.backward is None and regions.gap is None


def test_one_wild_repeat_in_the_gap_is_not_a_region() -> None:
    true = _lorentz(FREQS, 35e3, 3e3, 38.0)
    table = _speeds(true, seed=2)
    table.loc[(table["run"] == 2) & (table["freq_hz"] == 70e3), "speed_mm_s"] = -20.0  # a bump knocked the robot
    regions = detect_regions(aggregate_repeats(table))
    assert regions.forward is not None and regions.backward is None


def test_a_lost_step_inside_a_region_is_bridged_but_opposite_motion_is_not() -> None:
    true = _lorentz(FREQS, 35e3, 3e3, 38.0)
    table = _speeds(true, rel=0.0, absolute=0.0)
    table.loc[table["freq_hz"] == 36e3, "speed_mm_s"] = np.nan
    whole = detect_regions(aggregate_repeats(table)).forward
    table.loc[table["freq_hz"] == 39e3, "speed_mm_s"] = -5.0
    cut = detect_regions(aggregate_repeats(table)).forward
    assert whole is not None and cut is not None
    assert whole.lo_hz < 35e3 < 36e3 < whole.hi_hz
    assert cut.hi_hz == 38e3 and cut.lo_hz == whole.lo_hz


def test_noiseless_prediction_has_exact_peaks_and_zero_spread() -> None:
    regions = detect_regions(curve_from_model(FREQS[::-1], _true_curve(FREQS[::-1])))
    assert regions.forward.peak_hz == 35e3 and regions.forward.peak_hz_err == 0.0
    assert regions.backward.peak_hz == 76e3 and regions.forward.peak_mm_s == pytest.approx(38.0, rel=0.01)


def test_comparison_rows_and_residual_signs() -> None:
    predicted = detect_regions(curve_from_model(FREQS, _true_curve(FREQS)))
    shifted = detect_regions(curve_from_model(FREQS, _true_curve(FREQS - 2e3)))
    rows = {(r.feature, r.quantity): r for r in compare_regions(shifted, predicted)}
    assert rows[("forward", "peak frequency")].residual == pytest.approx(2e3)
    assert rows[("backward", "peak frequency")].residual == pytest.approx(2e3)
    assert rows[("forward", "peak speed")].unit == "mm/s"
    assert rows[("gap", "lower bound")].measured == shifted.gap.lo_hz
    assert rows[("forward", "peak frequency")].relative == pytest.approx(2e3 / 35e3)


def test_comparison_with_a_missing_region_leaves_blanks() -> None:
    only_forward = detect_regions(curve_from_model(FREQS, _lorentz(FREQS, 35e3, 3e3, 38.0)))
    both = detect_regions(curve_from_model(FREQS, _true_curve(FREQS)))
    row = next(r for r in compare_regions(only_forward, both) if r.feature == "backward")
    assert row.measured is None and row.predicted is not None and row.residual is None


def test_curve_residuals() -> None:
    curve = aggregate_repeats(_speeds(_true_curve(FREQS), rel=0.0, absolute=0.0))
    exact = curve_residuals(curve, FREQS, _true_curve(FREQS))
    assert exact.n == FREQS.size and exact.rms_mm_s == pytest.approx(0.0, abs=1e-12)
    offset = curve_residuals(curve, FREQS, _true_curve(FREQS) - 1.0)
    assert offset.bias_mm_s == pytest.approx(1.0) and offset.rms_mm_s == pytest.approx(1.0)
    outside = curve_residuals(curve, np.array([200e3, 300e3]), np.array([1.0, 1.0]))
    assert outside.n == 0


@settings(max_examples=40, deadline=None)
@given(centre=st.floats(20e3, 80e3), width=st.floats(1e3, 8e3), height=st.floats(-40.0, 40.0).filter(
    lambda h: abs(h) > 2.0), seed=st.integers(0, 10_000))
def test_a_region_holds_its_peak_and_its_bounds_are_ordered(centre: float, width: float, height: float,
                                                             seed: int) -> None:
    regions = detect_regions(aggregate_repeats(_speeds(_lorentz(FREQS, centre, width, height), seed=seed)),
                             RegionOptions(bootstrap=20))
    found = regions.forward if height > 0 else regions.backward
    assert found is not None
    assert found.lo_hz <= found.peak_hz <= found.hi_hz
    assert abs(found.peak_hz - centre) <= max(2e3, width)
    assert np.sign(found.peak_mm_s) == np.sign(height)


def test_one_repeat_says_its_errors_are_tracking_only() -> None:
    curve = aggregate_repeats(_speeds(_true_curve(FREQS), repeats=1, seed=3).assign(speed_se_mm_s=5e-4))
    assert curve.repeats == 1 and curve.error_kind == "tracking-only"
    assert np.allclose(curve.bars_mm_s, 5e-4)  # the bars drawn are the tracking error, and are labelled so
    assert "1 repeat" in curve.sem_kind and "point-to-point" in curve.sem_kind
    assert np.all(curve.sem_mm_s > 0.1)  # significance is judged against the curve's own scatter, not 5e-4
    three = aggregate_repeats(_speeds(_true_curve(FREQS), repeats=3, seed=3))
    assert three.error_kind == "std between repeats" and "between 3 repeats" in three.sem_kind


@pytest.mark.parametrize("seed", range(5))
def test_one_repeat_of_noise_is_not_called_a_band(seed: int) -> None:
    """With one repeat the tracking error (5e-4 mm/s) is ~1000x below the real scatter; noise of 1 mm/s must
    not pass as a region (it did when the 3-SE test used the tracking error)."""
    noise = _speeds(np.zeros(FREQS.size), repeats=1, rel=0.0, absolute=1.0, seed=seed).assign(speed_se_mm_s=5e-4)
    regions = detect_regions(aggregate_repeats(noise))
    assert regions.forward is None and regions.backward is None


def test_one_repeat_still_finds_real_bands() -> None:
    regions = detect_regions(aggregate_repeats(_speeds(_true_curve(FREQS), repeats=1, seed=4)
                                               .assign(speed_se_mm_s=5e-4)))
    assert regions.forward.peak_hz == pytest.approx(35e3, abs=1e3)
    assert regions.backward.peak_hz == pytest.approx(76e3, abs=1e3)
