"""The report's figures: speed plot and path mosaic, built without pyplot and encoded as PNG and SVG."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from labrig.analysis.compare import aggregate_repeats, detect_regions
from labrig.analysis.plots import ModelCurve, PathThumb, SpeedSeries, figure_bytes, path_mosaic, speed_figure

FREQS = np.arange(20e3, 60e3 + 1, 1e3)


def _series(label: str, peak_hz: float, fitted: bool = True) -> SpeedSeries:
    true = 30.0 / (1 + ((FREQS - peak_hz) / 2e3) ** 2)
    table = pd.DataFrame([{"run": r, "freq_hz": f, "speed_mm_s": v + 0.3 * r} for r in (1, 2, 3)
                          for f, v in zip(FREQS, true)])
    measured = aggregate_repeats(table)
    models = [ModelCurve("nominal", FREQS, true)] + ([ModelCurve("fit", FREQS, 0.9 * true, "fitted")] if fitted else [])
    return SpeedSeries(label, measured, models, {"f_y": peak_hz + 1e3, "f_yn": 90e3}, detect_regions(measured))


def test_speed_figure_marks_resonances_inside_the_band_only() -> None:
    fig = speed_figure([_series("a", 30e3), _series("b", 45e3, fitted=False)], title="t")
    top, bottom = fig.axes
    assert top.get_xlim()[0] < 20 and top.get_xlim()[1] > 60 and top.get_xlim()[1] < 62
    labels = [t.get_text() for t in top.texts]
    assert labels.count("$f_y$") == 2 and "$f_{y-}$" not in labels  # f_yn = 90 kHz lies outside 20–60 kHz
    legend = sorted(t.get_text() for t in top.get_legend().get_texts())
    assert legend == ["a: fit", "a: measured (mean ± std between 3 repeats)", "a: nominal",
                      "b: measured (mean ± std between 3 repeats)", "b: nominal"]
    assert len(bottom.containers) == 2  # one residual series per session


def test_speed_figure_without_a_measurement() -> None:
    fig = speed_figure([SpeedSeries("model only", None, [ModelCurve("nominal", FREQS, np.sin(FREQS / 5e3))])])
    png = figure_bytes(fig, "png")
    with Image.open(io.BytesIO(png)) as image:
        assert image.size == (990, 594)  # 11 × 6.6 in at 90 dpi


def test_path_mosaic_draws_every_step_and_its_quality() -> None:
    t = np.linspace(0, 1, 60)
    thumbs = [PathThumb(f"{k} kHz", 40 + 5 * t * k, 36 + 0.1 * np.sin(9 * t), np.ones(60, bool), note="+5 mm/s")
              for k in range(1, 15)]
    thumbs.append(PathThumb("lost", np.empty(0), np.empty(0), np.empty(0, bool), "lost", ["dot lost"]))
    fig = path_mosaic(thumbs, columns=5, title="repeat 1")
    ax = fig.axes[0]
    assert len(ax.patches) == 15 and len(ax.lines) == 2 * 14  # a path and a start dot per tracked step
    assert ax.patches[-1].get_edgecolor()[:3] == (0.8392156862745098, 0.15294117647058825, 0.1568627450980392)
    root = ET.fromstring(figure_bytes(fig, "svg"))
    assert root.tag.endswith("svg")


def test_fitted_curves_have_colours_of_their_own() -> None:
    fig = speed_figure([_series("a", 30e3), _series("b", 45e3)])
    top = fig.axes[0]
    colours = {line.get_label(): line.get_color() for line in top.get_lines() if not line.get_label().startswith("_")}
    fits = [colours["a: fit"], colours["b: fit"]]
    assert len(set(fits)) == 2 and not set(fits) & {colours["a: nominal"], colours["b: nominal"]}


def test_one_repeat_bars_are_labelled_tracking_only() -> None:
    table = pd.DataFrame({"run": 1, "freq_hz": FREQS, "speed_mm_s": 30.0 / (1 + ((FREQS - 3e4) / 2e3) ** 2),
                          "speed_se_mm_s": 5e-4})
    measured = aggregate_repeats(table)
    assert measured.error_kind == "tracking-only"
    fig = speed_figure([SpeedSeries("a", measured, [ModelCurve("nominal", FREQS, measured.mean_mm_s)])])
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "a: measured (1 repeat; bars: tracking-only SE, not the run-to-run scatter)" in legend


def test_path_mosaic_draws_all_cells_to_one_scale_with_a_scale_bar() -> None:
    t = np.linspace(0, 1, 30)
    fast = PathThumb("fast", 23.0 * t, 0 * t, np.ones(30, bool), note="+23.0 mm/s")
    slow = PathThumb("slow", 0.1 * t, 0 * t, np.ones(30, bool), note="+0.1 mm/s")
    fig = path_mosaic([fast, slow], columns=2)
    ax = fig.axes[0]
    paths = [line for line in ax.get_lines() if len(line.get_xdata()) == 30]
    spans = [np.ptp(line.get_xdata()) for line in paths]
    assert spans[0] / spans[1] == pytest.approx(230, rel=1e-6)  # same mm per cell: the slow path looks slow
    texts = [t.get_text() for t in fig.texts]
    assert any(text.endswith("mm (same scale in every cell)") for text in texts)
    assert min(t.get_fontsize() for t in ax.texts) >= 7.5
