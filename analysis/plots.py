"""Figures of the report: speed against frequency (measured ± scatter, model curves, resonances, residuals)
and per-step thumbnails of the tracked path. Figures are built with matplotlib's object API (no pyplot state)."""

from __future__ import annotations

import io
import itertools
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from labrig.analysis.compare import RegionSet, SpeedCurve, predicted_at

#: How resonances are labelled on the plot (the keys are those of `Resonances.frequencies_hz()`).
RESONANCE_LABELS = {"f_theta": r"$f_\theta$", "f_y": r"$f_y$", "f_yp": r"$f_{y+}$", "f_yn": r"$f_{y-}$"}
QUALITY_COLOURS = {"ok": "#2ca02c", "warn": "#ff7f0e", "lost": "#d62728"}
_KHZ = 1e-3
#: Line styles of fitted curves (nominal curves are solid, resonance markers dotted).
_FITTED_STYLES = ["--", "-.", (0, (6, 1.5, 1, 1.5, 1, 1.5))]


@dataclass(frozen=True)
class ModelCurve:
    """A predicted speed curve; `kind` picks its line style (nominal solid, fitted dashed)."""

    label: str
    freq_hz: np.ndarray
    speed_mm_s: np.ndarray
    kind: Literal["nominal", "fitted"] = "nominal"


@dataclass(frozen=True)
class SpeedSeries:
    """One session on the speed plot: its measurement, its model curves and its resonances (Hz)."""

    label: str
    measured: SpeedCurve | None
    models: Sequence[ModelCurve] = ()
    resonances_hz: Mapping[str, float] = field(default_factory=dict)
    regions: RegionSet | None = None


Quality = Literal["ok", "warn", "lost"]


@dataclass(frozen=True)
class PathThumb:
    """One step's tracked dot path (mm), which frames were found, and the step's quality flags."""

    label: str
    x_mm: np.ndarray
    y_mm: np.ndarray
    found: np.ndarray
    quality: Quality = "ok"
    flags: Sequence[str] = ()
    note: str = ""  # e.g. the step's speed, printed under the path


def speed_figure(series: Sequence[SpeedSeries], title: str | None = None) -> Figure:
    """Speed against frequency, mean ± std over repeats with the model curves and resonances marked, and
    below it the residual (measured − first model curve) of each series."""
    fig = Figure(figsize=(11, 6.6), layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
    lo, hi = _frequency_span(series)
    # Fitted curves take colours after the sessions' own, so no two curves on one plot share a colour.
    fit_colours = iter(f"C{i}" for i in itertools.count(len(series)))
    for index, item in enumerate(series):
        _draw_series(top, bottom, item, f"C{index}", index, (lo, hi), fit_colours)
    pad = 0.02 * (hi - lo) if hi > lo else 1e3
    top.set_xlim((lo - pad) * _KHZ, (hi + pad) * _KHZ)
    top.axhline(0.0, color="0.4", lw=0.8)
    bottom.axhline(0.0, color="0.4", lw=0.8)
    top.set_ylabel("speed (mm/s)")
    bottom.set_ylabel("measured −\npredicted (mm/s)")
    bottom.set_xlabel("drive frequency (kHz)")
    top.grid(alpha=0.3)
    bottom.grid(alpha=0.3)
    top.legend(loc="upper right", fontsize=8, ncols=2 if len(series) > 1 else 1)
    if title:
        top.set_title(title)
    return fig


def _frequency_span(series: Sequence[SpeedSeries]) -> tuple[float, float]:
    """Lowest and highest frequency measured or modelled (resonances outside it are not marked)."""
    freqs = [np.asarray(item.measured.freq_hz) for item in series if item.measured is not None]
    freqs += [np.asarray(model.freq_hz) for item in series for model in item.models]
    freqs = [f[np.isfinite(f)] for f in freqs if f.size]
    if not freqs:
        return 0.0, 1.0
    return float(min(f.min() for f in freqs)), float(max(f.max() for f in freqs))


def _draw_series(top, bottom, item: SpeedSeries, colour: str, index: int,  # noqa: ANN001
                 span: tuple[float, float], fit_colours: Iterator[str]) -> None:
    measured = item.measured
    if item.regions is not None:
        for region, hatch in ((item.regions.forward, None), (item.regions.backward, "//")):
            if region is not None:
                top.axvspan(region.lo_hz * _KHZ, region.hi_hz * _KHZ, color=colour, alpha=0.07, hatch=hatch, lw=0)
    fitted_styles = iter(_FITTED_STYLES * (1 + len(item.models) // len(_FITTED_STYLES)))
    for model in item.models:
        nominal = model.kind == "nominal"
        top.plot(model.freq_hz * _KHZ, model.speed_mm_s, color=colour if nominal else next(fit_colours),
                 ls="-" if nominal else next(fitted_styles), lw=1.1 if nominal else 1.6,
                 alpha=0.5 if nominal else 0.95, label=f"{item.label}: {model.label}")
    if measured is not None:
        spread = measured.bars_mm_s
        top.errorbar(measured.freq_hz * _KHZ, measured.mean_mm_s, yerr=spread, fmt="o", ms=3.5, color=colour,
                     ecolor=colour, elinewidth=0.9, capsize=2.5, label=f"{item.label}: {measured_label(measured)}")
        if item.models:
            reference = item.models[0]
            residual = measured.mean_mm_s - predicted_at(measured.freq_hz, reference.freq_hz, reference.speed_mm_s)
            bottom.errorbar(measured.freq_hz * _KHZ, residual, yerr=spread, fmt="o", ms=2.5, color=colour,
                            elinewidth=0.7, capsize=1.5)
    for name, freq in item.resonances_hz.items():
        if name not in RESONANCE_LABELS or not np.isfinite(freq) or not span[0] <= freq <= span[1]:
            continue
        top.axvline(freq * _KHZ, color=colour, ls=":", lw=1.0)
        bottom.axvline(freq * _KHZ, color=colour, ls=":", lw=0.8)
        # Labels of several series are staggered so they do not print over each other.
        height = 0.97 - 0.06 * index
        top.text(freq * _KHZ, height, RESONANCE_LABELS[name], transform=top.get_xaxis_transform(), color=colour,
                 ha="left", va="top", fontsize=9)


def measured_label(curve: SpeedCurve) -> str:
    """Legend text of measured points, saying what their error bars are."""
    if curve.repeats >= 2:
        return f"measured (mean ± std between {curve.repeats} repeats)"
    return "measured (1 repeat; bars: tracking-only SE, not the run-to-run scatter)"


def path_mosaic(thumbs: Sequence[PathThumb], columns: int = 10, title: str | None = None) -> Figure:
    """Each step's path in its own cell, all drawn to one scale (so a slow step looks slow) with a scale bar,
    framed by the step's quality colour, with its frequency and speed or flags."""
    rows = max(1, -(-len(thumbs) // columns))
    cell_in, title_in, bar_in = 1.25, 0.35 if title else 0.0, 0.35
    height = rows * cell_in + title_in + bar_in
    fig = Figure(figsize=(columns * cell_in, height))
    FigureCanvasAgg(fig)
    # Cells fill the figure exactly; a layout engine would measure every label and is slow for ~100 cells.
    ax = fig.add_axes((0.0, bar_in / height, 1.0, rows * cell_in / height))
    extent_mm = max((_extent(t) for t in thumbs), default=0.0)
    scale = _CELL_PATH / extent_mm if extent_mm > 0 else 0.0  # cells per mm, common to every cell
    for i, thumb in enumerate(thumbs):
        col, row = i % columns, i // columns
        _draw_cell(ax, thumb, col, rows - 1 - row, scale)
    ax.set_xlim(0, columns)
    ax.set_ylim(0, rows)
    ax.axis("off")
    _scale_bar(fig, scale, columns, bar_in / height)
    if title:
        fig.text(0.5, 1.0 - 0.5 * title_in / height, title, ha="center", va="center", fontsize=12)
    return fig


#: Share of a cell the longest path of a mosaic spans.
_CELL_PATH = 0.7


def _extent(thumb: PathThumb) -> float:
    found = np.asarray(thumb.found, bool)
    if not found.any():
        return 0.0
    x, y = np.asarray(thumb.x_mm, float)[found], np.asarray(thumb.y_mm, float)[found]
    return float(max(np.nanmax(x) - np.nanmin(x), np.nanmax(y) - np.nanmin(y)))


def _scale_bar(fig: Figure, scale: float, columns: int, strip: float) -> None:
    """A bar of a round length in mm at the bottom left, drawn to the cells' common scale."""
    if scale <= 0:
        return
    target = 0.6 / scale  # mm that span about 0.6 cell
    length = max(v * 10.0**e for e in range(-3, 4) for v in (1, 2, 5) if v * 10.0**e <= target) \
        if target >= 1e-3 else target
    width = length * scale / columns  # figure fraction
    y = 0.5 * strip
    fig.add_artist(Line2D([0.01, 0.01 + width], [y, y], color="0.1", lw=3, transform=fig.transFigure))
    fig.text(0.02 + width, y, f"{length:g} mm (same scale in every cell)", ha="left", va="center", fontsize=10)


def _draw_cell(ax, thumb: PathThumb, col: int, row: int, scale: float) -> None:  # noqa: ANN001
    colour = QUALITY_COLOURS[thumb.quality]
    ax.add_patch(Rectangle((col + 0.04, row + 0.04), 0.92, 0.92, fill=False, ec=colour, lw=1.6))
    x, y = _fit_into_cell(np.asarray(thumb.x_mm, float), np.asarray(thumb.y_mm, float),
                          np.asarray(thumb.found, bool), scale)
    if x.size:
        ax.plot(col + 0.5 + x, row + 0.47 + y, color="0.15", lw=1.0)
        start = np.flatnonzero(np.isfinite(x))
        if start.size:
            ax.plot(col + 0.5 + x[start[0]], row + 0.47 + y[start[0]], "o", ms=3, color="#1f77b4")
    ax.text(col + 0.5, row + 0.9, thumb.label, ha="center", va="top", fontsize=9)
    if thumb.flags:
        ax.text(col + 0.5, row + 0.08, _short(thumb.flags), ha="center", va="bottom", fontsize=7.5, color=colour)
    elif thumb.note:
        ax.text(col + 0.5, row + 0.08, thumb.note, ha="center", va="bottom", fontsize=8.5, color="0.25")


def _fit_into_cell(x: np.ndarray, y: np.ndarray, found: np.ndarray, scale: float) -> tuple[np.ndarray, ...]:
    """Path centred on its middle and scaled by `scale` cells per mm; lost frames are gaps."""
    if x.size == 0 or not found.any():
        return np.empty(0), np.empty(0)
    x = np.where(found, x, np.nan)
    y = np.where(found, y, np.nan)
    cx, cy = np.nanmean([np.nanmin(x), np.nanmax(x)]), np.nanmean([np.nanmin(y), np.nanmax(y)])
    # Image y grows downwards; flip it so the thumbnail looks like the video.
    return (x - cx) * scale, -(y - cy) * scale


def _short(flags: Sequence[str], limit: int = 26) -> str:
    text = ", ".join(flags)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def figure_bytes(fig: Figure, fmt: Literal["png", "svg"], dpi: int = 90) -> bytes:
    """The figure encoded as PNG or SVG (text as paths, so the SVG needs no fonts)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=dpi, metadata={"Date": None} if fmt == "svg" else None)
    return buffer.getvalue()
