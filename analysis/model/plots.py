"""Figures of the model in the paper's style, drawn with matplotlib's object API (no pyplot global state)."""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from labrig.analysis.model.regimes import REGIME_COLOURS, Regime
from labrig.analysis.model.resonances import Resonances
from labrig.analysis.model.result import SimulationResult
from labrig.analysis.model.sweeps import STATUS_TEXT, SteadySweep, SweepResult

_RESONANCE_LINES = (("f_theta", r"$f_\theta$", "tab:green"), ("f_y", r"$f_y$", "tab:purple"),
                    ("f_yp", r"$f_{y_p}$", "tab:blue"), ("f_yn", r"$f_{y_n}$", "tab:red"))


def plot_sweep(result: SweepResult | SteadySweep, path: str | Path, res: Resonances | None = None,
               title: str = "") -> None:
    """Speed (mm/s) against frequency (kHz), with the linear resonances marked as in the paper's sweep figure.

    Frequencies without a speed (a breakdown, an unsettled steady run) are marked on the axis with their status,
    so a gap in the curve is never left unexplained."""
    import textwrap

    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.add_subplot()
    khz = result.freq_hz / 1e3
    speed = result.speed * 1e3
    ax.plot(khz, speed, color="black", lw=1.2, marker="." if khz.size <= 200 else None)
    ax.axhline(0.0, color="grey", lw=0.6)
    missing = ~np.isfinite(speed)
    if missing.any():
        words = [STATUS_TEXT.get(int(s), str(s)) if isinstance(s, int | np.integer) else str(s)
                 for s in np.asarray(result.status)[missing]]
        for word, colour in zip(sorted(set(words)), ("tab:orange", "tab:grey", "tab:brown", "tab:pink")):
            at = khz[missing][np.array(words) == word]
            ax.plot(at, np.zeros_like(at), ls="none", marker="|", ms=14, mew=1.5, color=colour,
                    label=f"no speed: {word} ({at.size})")
    if res is not None:
        for attr, label, colour in _RESONANCE_LINES:
            f = getattr(res, attr) / 1e3
            if khz.min() <= f <= khz.max():
                ax.axvline(f, color=colour, ls="--", lw=0.9, label=f"{label} = {f:.2f} kHz")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel("drive frequency (kHz)")
    ax.set_ylabel("mean speed (mm/s)")
    ax.set_title(textwrap.fill(title or "model speed vs frequency", 90), fontsize="medium")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)


def _coloured(ax, x: np.ndarray, y: np.ndarray, regime: np.ndarray) -> None:
    """A curve whose pieces take the colour of the regime they belong to."""
    points = np.column_stack([x, y])
    segments = np.stack([points[:-1], points[1:]], axis=1)
    colours = [REGIME_COLOURS[Regime(int(r))] for r in regime[:-1]]
    ax.add_collection(LineCollection(list(segments), colors=colours, linewidths=0.8))
    ax.autoscale_view()


def plot_phase_portraits(sim: SimulationResult, path: str | Path | BinaryIO, title: str = "") -> None:
    """Time traces and phase portraits coloured by regime: black stick, blue tip forward, red tip backward."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axes = fig.subplots(2, 3)
    t_ms = sim.t * 1e3 if sim.duration < 1.0 else sim.t
    t_unit = "ms" if sim.duration < 1.0 else "s"
    scale, unit = (1e6, "µm") if sim.params.leg_length < 0.1 else (1.0, "m")
    x0 = sim.x[0]
    y0 = sim.y[0]
    panels = [
        (t_ms, (sim.x - x0) * scale, f"t ({t_unit})", f"x - x(0) ({unit})"),
        (t_ms, (sim.y - y0) * scale, f"t ({t_unit})", f"y - y(0) ({unit})"),
        (t_ms, sim.x_l * scale, f"t ({t_unit})", f"tip x_l ({unit})"),
        ((sim.y - y0) * scale, sim.y_dot, f"y - y(0) ({unit})", "dy/dt (m/s)"),
        (sim.theta, sim.theta_dot, "theta (rad)", "dtheta/dt (rad/s)"),
        (sim.x_dot, sim.y_dot, "dx/dt (m/s)", "dy/dt (m/s)"),
    ]
    for ax, (x, y, xlabel, ylabel) in zip(axes.flat, panels):
        _coloured(ax, np.asarray(x), np.asarray(y), sim.regime)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=REGIME_COLOURS[r], label=label)
               for r, label in ((Regime.STICK, "stick"), (Regime.FORWARD, "tip forward"),
                                (Regime.BACKWARD, "tip backward"))]
    fig.legend(handles=handles, loc="outside upper right", ncols=3, fontsize="small")
    fig.suptitle(title or "model run")
    fig.savefig(path, dpi=120)
