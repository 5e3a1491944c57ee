"""`labrig study --plot`: maps of the per-parameter-set summary over the varied parameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

PANELS = (("fwd_peak_hz", "forward peak (kHz)", 1e-3), ("fwd_peak_mm_s", "forward peak speed (mm/s)", 1.0),
          ("bwd_peak_hz", "backward peak (kHz)", 1e-3), ("bwd_peak_mm_s", "backward peak speed (mm/s)", 1.0))


#: Axis labels of the robot fields a study varies, with their units (the values are in SI, as the profile's).
UNITS = {"kappa": "κ (N·m/rad)", "mu_k": "μ_k", "mu_s": "μ_s", "damping": "ζ, torsional damping (N·m·s/rad)",
         "theta0": "θ0 (rad)", "mass": "m (kg)", "leg_length": "R (m)", "g": "g (m/s²)",
         "drive_amplitude_per_volt": "drive amplitude per volt (m/V)"}


def axis_label(name: str) -> str:
    """A varied parameter's name with its unit, for the maps' axes."""
    return UNITS.get(name, name)


def _slice(summary: pd.DataFrame, varied: list[str]) -> tuple[pd.DataFrame, str]:
    """The rows at the middle value of every varied parameter after the first two, and a note saying so."""
    notes = []
    for name in varied[2:]:
        levels = np.sort(summary[name].unique())
        middle = levels[len(levels) // 2]
        summary = summary[summary[name] == middle]
        notes.append(f"{name} = {middle:.4g}")
    return summary, ", ".join(notes)


def plot_study(summary: pd.DataFrame, varied: list[str], path: Path, title: str) -> None:
    """Four panels (forward/backward peak frequency and speed): a colour map over the first two varied
    parameters (the others at their middle value), or curves against the one varied parameter."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    data, note = _slice(summary, varied)
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2)
    for ax, (column, label, scale) in zip(axes.ravel(), PANELS):
        if len(varied) == 1:
            ax.plot(data[varied[0]], data[column] * scale, "o-")
            ax.set_xlabel(axis_label(varied[0]))
            ax.set_ylabel(label)
        else:
            grid = data.pivot_table(index=varied[1], columns=varied[0], values=column, dropna=False) * scale
            x, y = grid.columns.to_numpy(float), grid.index.to_numpy(float)
            mesh = ax.pcolormesh(x, y, grid.to_numpy(float), shading="nearest")
            fig.colorbar(mesh, ax=ax, label=label)
            ax.set_xlabel(axis_label(varied[0]))
            ax.set_ylabel(axis_label(varied[1]))
        ax.set_title(label)
    fig.suptitle(title + (f" ({note})" if note else ""))
    fig.savefig(path, dpi=110)
