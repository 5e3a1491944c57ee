"""Draw the tracked path over the first frame of a video, to check at a glance what was tracked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from labrig.analysis.video import open_video


def first_frame(video_path: str | Path, fps: float | None = None) -> np.ndarray:
    """The first decodable frame of a video."""
    with open_video(video_path, fps=fps) as source:
        for _, _, frame in source:
            return np.array(frame, copy=True)
    raise AssertionError("unreachable: an empty video raises VideoError")


def plot_overlay(video: str | Path | np.ndarray, track: pd.DataFrame, out_png: str | Path,
                 title: str | None = None) -> Path:
    """Save a PNG of the path (coloured by time) on the first frame (`video` is a path or the frame itself)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib is slow to import; only here
    from matplotlib.figure import Figure

    frame = video if isinstance(video, np.ndarray) else first_frame(video)
    height, width = frame.shape[:2]
    figure = Figure(figsize=(width / 100.0, height / 100.0), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    vmax = 255 if frame.dtype == np.uint8 else float(np.percentile(frame, 99.9)) or 1.0
    axes.imshow(frame, cmap="gray", vmin=0, vmax=vmax, interpolation="nearest")
    found = track[track["found"].astype(bool)]
    if not found.empty:
        axes.plot(found["x_px"], found["y_px"], "-", color="orange", linewidth=1.0, alpha=0.8)
        points = axes.scatter(found["x_px"], found["y_px"], c=found["t_s"], cmap="viridis", s=6, zorder=3)
        axes.plot(found["x_px"].iloc[0], found["y_px"].iloc[0], "o", markersize=10, markerfacecolor="none",
                  markeredgecolor="lime", markeredgewidth=2, zorder=4)
        axes.plot(found["x_px"].iloc[-1], found["y_px"].iloc[-1], "x", markersize=10, color="red",
                  markeredgewidth=2, zorder=4)
        colorbar = figure.colorbar(points, cax=axes.inset_axes((0.955, 0.55, 0.012, 0.4)))
        colorbar.set_label("t (s)", color="white")
        colorbar.ax.tick_params(colors="white")
    rejected = ~track["found"].astype(bool)
    lost = int(rejected.sum())
    if lost and len(found) >= 2:  # rejected frames as magenta crosses where the path puts them (interpolated in time)
        t = track["t_s"].to_numpy()
        xs = np.interp(t[rejected], found["t_s"], found["x_px"])
        ys = np.interp(t[rejected], found["t_s"], found["y_px"])
        axes.scatter(xs, ys, marker="x", s=22, color="magenta", linewidths=1.2, zorder=5)
    reasons = ""
    if lost and "status" in track:
        counts = track.loc[rejected, "status"].value_counts()
        reasons = " (" + ", ".join(f"{n} {reason}" for reason, n in counts.items()) + ")"
    rejected_note = f", {lost} rejected{reasons} (magenta x)" if lost else ""
    label = title or f"{len(found)} of {len(track)} frames found" + rejected_note
    axes.text(8, 20, label, color="yellow", fontsize=max(5.0, min(11.0, width / 55.0)), va="top",
              bbox={"facecolor": "black", "alpha": 0.5, "edgecolor": "none"})
    axes.set_xlim(-0.5, width - 0.5)
    axes.set_ylim(height - 0.5, -0.5)
    axes.set_axis_off()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=100)
    return out
