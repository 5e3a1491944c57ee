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
                    roi: tuple[int, int, int, int] | None = None, limit: int = 5,
                    min_radius_px: float = 1.5) -> list[Candidate]:
    """Candidates for the dot in `frame` (or its `roi` x, y, w, h), best first; `sign` is +1 bright, -1 dark.

    With `radius_px` the area must be within 1/4..4 of the dot's; otherwise between the min and max radius.
    """
    x_off, y_off = 0, 0
    if roi is not None:
        x, y, w, h = roi
        x_off, y_off = max(0, x), max(0, y)
        frame = frame[y_off:max(y_off, y + h), x_off:max(x_off, x + w)]
    if frame.size == 0 or min(frame.shape) < 3:
        return []
    if frame.dtype not in (np.uint8, np.uint16):
        frame = frame.astype(np.float32)
    scale = 2 if (radius_px or max_radius_px) >= 5 and min(frame.shape) >= 32 else 1
    image = cv2.pyrDown(frame) if scale == 2 else frame
    size = 2 * int(math.ceil(max_radius_px / scale)) + 1
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    tophat = cv2.morphologyEx(image, cv2.MORPH_TOPHAT if sign > 0 else cv2.MORPH_BLACKHAT, kernel)
    sample = tophat[::3, ::3].astype(np.float32)
    centre = float(np.median(sample))
    noise = 1.4826 * float(np.median(np.abs(sample - centre)))
    peak = float(tophat.max())
    level = max(centre + 6.0 * noise, 0.25 * peak)
    if peak <= level or peak <= 0:
        return []
    binary = (tophat > level).view(np.uint8)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if count <= 1:
        return []
    area_scale = scale * scale
    min_area = 0.6 * math.pi * min_radius_px ** 2 if radius_px is None else 0.25 * math.pi * radius_px ** 2
    max_area = math.pi * max_radius_px ** 2 * 2.5 if radius_px is None else 4.0 * math.pi * radius_px ** 2
    areas = stats[:, cv2.CC_STAT_AREA] * area_scale
    spans = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]) * scale
    fills = areas / (math.pi * (0.5 * spans) ** 2)
    plausible = (areas >= min_area) & (areas <= max_area) & (spans <= 3.0 * max_radius_px) & (fills >= 0.3)
    plausible[0] = False
    found: list[Candidate] = []
    for label in np.flatnonzero(plausible):
        x, y, w, h = (int(v) for v in stats[label, :4])
        inside = labels[y:y + h, x:x + w] == label
        mass = float(tophat[y:y + h, x:x + w][inside].sum(dtype=np.float64))
        cx, cy = centroids[label]
        found.append(Candidate(x=float(cx) * scale + x_off, y=float(cy) * scale + y_off, area=float(areas[label]),
                               mass=mass * area_scale, contrast=mass / float(stats[label, cv2.CC_STAT_AREA])))
    found.sort(key=lambda c: c.mass, reverse=True)
    return found[:limit]
