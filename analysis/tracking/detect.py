"""Full-frame search for dot candidates, used to acquire the dot and to re-acquire it when lost.

A white (or black, for a dark dot) top-hat keeps bright features smaller than the largest expected dot and
removes the background and large bright regions; components above a noise-based threshold are ranked by
their integrated contrast ("mass"), after gating on size and compactness. It runs at half resolution when
the dot is large enough, so a 1280x720 search costs a few milliseconds; the tracker refines the winner at
full resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Candidate:
    """A possible dot: rough centre (full-resolution px), area (px), integrated and peak contrast."""

    x: float
    y: float
    area: float
    mass: float
    contrast: float


def find_candidates(frame: np.ndarray, sign: float, max_radius_px: float, radius_px: float | None = None,
                    roi: tuple[int, int, int, int] | None = None, limit: int = 5) -> list[Candidate]:
    """Candidates for the dot in `frame` (or its `roi` x, y, w, h), best first; `sign` is +1 bright, -1 dark."""
    x_off, y_off = 0, 0
    if roi is not None:
        x, y, w, h = roi
        x_off, y_off = max(0, x), max(0, y)
        frame = frame[y_off:max(y_off, y + h), x_off:max(x_off, x + w)]
    if frame.size == 0 or min(frame.shape) < 3:
        return []
    signal = frame.astype(np.float32)
    if sign < 0:
        signal = -signal
    scale = 2 if (radius_px or max_radius_px) >= 5 and min(frame.shape) >= 32 else 1
    if scale == 2:
        signal = cv2.pyrDown(signal)
    size = 2 * int(math.ceil(max_radius_px / scale)) + 1
    opened = cv2.morphologyEx(signal, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (size, size)))
    tophat = signal - opened
    sample = tophat[::3, ::3]
    centre = float(np.median(sample))
    noise = 1.4826 * float(np.median(np.abs(sample - centre)))
    peak = float(tophat.max())
    level = max(centre + 6.0 * noise, 0.25 * peak)
    if peak <= level or peak <= 0:
        return []
    binary = (tophat > level).astype(np.uint8)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if count <= 1:
        return []
    mass = np.bincount(labels.ravel(), weights=tophat.ravel(), minlength=count)
    area_scale = scale * scale
    min_area = math.pi * 1.5 ** 2 if radius_px is None else 0.25 * math.pi * radius_px ** 2
    max_area = math.pi * max_radius_px ** 2 * 2.5 if radius_px is None else 4.0 * math.pi * radius_px ** 2
    found: list[Candidate] = []
    for label in range(1, count):
        area = stats[label, cv2.CC_STAT_AREA] * area_scale
        span = max(stats[label, cv2.CC_STAT_WIDTH], stats[label, cv2.CC_STAT_HEIGHT]) * scale
        if not (min_area <= area <= max_area) or span > 3.0 * max_radius_px:
            continue
        fill = area / (math.pi * (0.5 * span) ** 2)
        if fill < 0.3:
            continue
        cx, cy = centroids[label]
        found.append(Candidate(x=cx * scale + x_off, y=cy * scale + y_off, area=area,
                               mass=float(mass[label]) * area_scale,
                               contrast=float(mass[label]) / stats[label, cv2.CC_STAT_AREA]))
    found.sort(key=lambda c: c.mass, reverse=True)
    return found[:limit]
