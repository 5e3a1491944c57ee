"""Orientation of the robot's body around the dot, for a forward axis of "auto".

The body is the region of the surround's grey class (Otsu split of a window around the dot) connected to the
dot; the axis is its principal axis from second moments. It is an axis (modulo 180 degrees): a top view
cannot tell front from back, so the caller resolves the sign.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def body_axis_deg(frame: np.ndarray, dot_x: float, dot_y: float, dot_radius_px: float,
                  min_elongation: float = 1.15) -> float | None:
    """Body axis angle in [0, 180) degrees (image coordinates), or None if the body is not clearly elongated."""
    half = int(math.ceil(12 * dot_radius_px + 20))
    h, w = frame.shape
    x0, y0 = max(0, int(dot_x) - half), max(0, int(dot_y) - half)
    x1, y1 = min(w, int(dot_x) + half + 1), min(h, int(dot_y) + half + 1)
    crop = frame[y0:y1, x0:x1]
    if crop.size == 0:
        return None
    scaled = cv2.normalize(crop.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    crop8 = cv2.GaussianBlur(scaled, (5, 5), 0)
    level, binary = cv2.threshold(crop8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    cx, cy = dot_x - x0, dot_y - y0
    ys, xs = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
    distance = np.hypot(xs - cx, ys - cy)
    ring = (distance >= dot_radius_px + 3) & (distance <= dot_radius_px + 6)
    if not ring.any():
        return None
    surround_bright = float(crop8[ring].mean()) > level
    body = (binary > 0) if surround_bright else (binary == 0)
    body = (body | (distance <= dot_radius_px + 3)).astype(np.uint8)
    count, labels = cv2.connectedComponents(body, connectivity=8)
    label = labels[int(round(cy)), int(round(cx))]
    if label == 0:
        return None
    region = (labels == label).astype(np.uint8)
    if region[0, :].any() or region[-1, :].any() or region[:, 0].any() or region[:, -1].any():
        inner = (x0 > 0 and region[:, 0].any()) or (y0 > 0 and region[0, :].any()) \
            or (x1 < w and region[:, -1].any()) or (y1 < h and region[-1, :].any())
        if inner:
            return None  # merged with the background: no separate body to measure
    m = cv2.moments(region, binaryImage=True)
    if m["m00"] < 4 * math.pi * dot_radius_px ** 2:
        return None
    mu20, mu02, mu11 = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
    spread = math.hypot(mu20 - mu02, 2 * mu11)
    major, minor = 0.5 * (mu20 + mu02) + 0.5 * spread, 0.5 * (mu20 + mu02) - 0.5 * spread
    if minor <= 0 or math.sqrt(major / minor) < min_elongation:
        return None
    return math.degrees(0.5 * math.atan2(2 * mu11, mu20 - mu02)) % 180.0
