"""The page's figures, drawn with matplotlib's object API; each returns PNG bytes."""

from __future__ import annotations

import io

import numpy as np
from matplotlib.figure import Figure

from labrig.analysis.model import SimulationResult, resonances
from labrig.analysis.model.plots import plot_phase_portraits
from labrig.paper.reproduction import ROBOTS, Reproduction
from labrig.robot import load_robot

_COLOURS = {"60deg": "tab:blue", "45deg": "tab:orange"}


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    return buffer.getvalue()


def phase_portraits(run: SimulationResult, title: str) -> bytes:
    """The paper's panels: time series and phase portraits coloured by regime (black stick, blue/red slip)."""
    buffer = io.BytesIO()
    plot_phase_portraits(run, buffer, title=title)
    return buffer.getvalue()


def resonance_pair(r: Reproduction) -> bytes:
    """y(t) of the mu_s = 0 pair against the slip equilibria y_p and y_n."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for ax, run in zip(axes, r.resonance):
        ax.plot(run.run.t, run.run.y, color="black", lw=0.7)
        ax.axhline(run.y_bar_p, color="tab:blue", ls="--", lw=0.9, label=r"$\bar y_p$")
        ax.axhline(run.y_bar_n, color="tab:red", ls="--", lw=0.9, label=r"$\bar y_n$")
        state = "resonant" if run.breakdown_s else "non-resonant"
        ax.set_title(f"mu_k = {run.mu_k}: {state}"
                     + (f", leg vertical at {run.breakdown_s:.2f} s" if run.breakdown_s else ""))
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y (m)")
    axes[0].set_ylim(min(r.resonance[0].y_bar_p, r.resonance[0].y_min) - 0.01,
                     max(r.resonance[0].y_bar_n, r.resonance[0].y_max) + 0.01)
    axes[0].legend(fontsize="small")
    return _png(fig)


def theory_sweep(r: Reproduction) -> bytes:
    """The paper's theoretical sweep (2-ms transient, A = 1e-8 m) for both angles, resonances marked."""
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for name in ROBOTS:
        found = r.nominal[name]
        colour = _COLOURS[name]
        ax.plot(found.freq_hz / 1e3, found.speed_mm_s, color=colour, lw=1.1, label=f"{name} (kappa 25.58)")
        res = resonances(load_robot(name).params).frequencies_hz()
        for key, style in (("f_y", "--"), ("f_yp", ":"), ("f_yn", "-.")):
            ax.axvline(res[key] / 1e3, color=colour, ls=style, lw=0.7, alpha=0.7)
        stated, _ = r.stated[name]
        ax.plot(stated.freq_hz / 1e3, stated.speed_mm_s, color=colour, lw=0.8, alpha=0.5,
                label=f"{name} (stated kappa 0.1)")
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_xlabel("drive frequency (kHz)   [dashed f_y, dotted f_yp, dash-dot f_yn]")
    ax.set_ylabel("2-ms mean speed (mm/s)")
    ax.set_title("Theoretical sweep, the paper's 2-ms transient protocol")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return _png(fig)


def experiment(r: Reproduction, sim_curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> bytes:
    """Measured peak positions beside the model at the effective kappa and the calibrated sim robot's curve."""
    fig = Figure(figsize=(10, 6), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, name in zip(axes, ROBOTS):
        cal = r.calibrations[name]
        measured = r.findings.experiment.robots[name]
        ax.plot(cal.model.freq_hz / 1e3, cal.model.speed_mm_s, color="grey", lw=0.9,
                label=f"model, effective kappa {cal.kappa:.2f} N m/rad")
        freqs, speeds = sim_curves[name]
        ax.plot(freqs / 1e3, speeds, color=_COLOURS[name], marker=".", lw=1.0, label="calibrated sim robot (1 kHz)")
        for f_hz, label in ((measured.forward_peak_hz, "measured forward peak"),
                            (measured.backward_hz, "measured backward")):
            ax.axvline(f_hz / 1e3, color="black", ls="--", lw=0.8)
            ax.annotate(label, (f_hz / 1e3, ax.get_ylim()[1] * 0.85), fontsize="small", rotation=90,
                        ha="right", va="top")
        ax.axhline(0, color="grey", lw=0.6)
        ax.set_ylabel(f"{name} speed (mm/s)")
        ax.legend(fontsize="small", loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("drive frequency (kHz)")
    fig.suptitle("The paper's measured findings against the model and the sim bench's calibrated robots")
    return _png(fig)
