"""Sub-pixel localisation of one bright blob in a small window, compiled with numba.

`measure_blob` is the per-frame work of the tracker: label the pixels above a half-way threshold, pick the
component that best matches the prediction, estimate the local background from a ring around it, then take
the grey-level-weighted centroid of the pixels above a low threshold (weights = level - threshold, so the
surround contributes nothing and glints elsewhere in the window are ignored). One call per frame, no
allocation beyond a few window-sized buffers, so it costs about 15 microseconds for a 53 x 53 window.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Layout of the result vector.
FOUND, X, Y, AREA, PEAK, BACK, NOISE, EDGES, COMPONENTS, AREA_LOW, MASS = range(11)
RESULT_SIZE = 11
# Bits of result[EDGES]: which window borders the blob touches.
LEFT, RIGHT, TOP, BOTTOM = 1, 2, 4, 8


@njit(cache=True, nogil=True)
def _edge_bits(y: int, x: int, h: int, w: int) -> int:
    bits = 0
    if x == 0:
        bits |= 1
    if x == w - 1:
        bits |= 2
    if y == 0:
        bits |= 4
    if y == h - 1:
        bits |= 8
    return bits


@njit(cache=True, nogil=True)
def measure_blob(roi, sign, threshold, low_fraction, pred_x, pred_y, ref_area, distance_scale, min_area):  # noqa: C901
    """Locate the blob in `roi` (2-D, any numeric dtype) whose signal `sign * roi` exceeds `threshold`.

    The component chosen minimises distance-to-prediction / `distance_scale` plus |ln(area / ref_area)|
    (or minus ln(area) / 2 when `ref_area` is 0, preferring large blobs). Returns a float64 vector indexed
    by the module constants; result[FOUND] is 0 when no component of at least `min_area` pixels exists.
    """
    h, w = roi.shape
    out = np.zeros(RESULT_SIZE)
    labels = np.zeros((h, w), np.int32)
    stack = np.empty(h * w, np.int32)
    best_cost = np.inf
    best_label = 0
    best_cx = 0.0
    best_cy = 0.0
    best_area = 0
    best_peak = 0.0
    best_px = 0
    best_py = 0
    best_edges = 0
    count = 0
    for y0 in range(h):
        for x0 in range(w):
            if labels[y0, x0] != 0 or sign * roi[y0, x0] <= threshold:
                continue
            count += 1
            labels[y0, x0] = count
            stack[0] = y0 * w + x0
            top = 1
            area = 0
            sx = 0.0
            sy = 0.0
            peak = -np.inf
            px = x0
            py = y0
            edges = 0
            while top > 0:
                top -= 1
                y = stack[top] // w
                x = stack[top] - y * w
                value = sign * roi[y, x]
                area += 1
                sx += x
                sy += y
                if value > peak:
                    peak = value
                    px = x
                    py = y
                edges |= _edge_bits(y, x, h, w)
                for dy in range(-1, 2):
                    ny = y + dy
                    if ny < 0 or ny >= h:
                        continue
                    for dx in range(-1, 2):
                        nx = x + dx
                        if nx < 0 or nx >= w or labels[ny, nx] != 0:
                            continue
                        if sign * roi[ny, nx] > threshold:
                            labels[ny, nx] = count
                            stack[top] = ny * w + nx
                            top += 1
            if area < min_area:
                continue
            cx = sx / area
            cy = sy / area
            distance = math.hypot(cx - pred_x, cy - pred_y) / distance_scale
            if ref_area > 0:
                cost = distance + abs(math.log(area / ref_area))
            else:
                cost = distance - 0.5 * math.log(area)
            if cost < best_cost:
                best_cost = cost
                best_label = count
                best_cx = cx
                best_cy = cy
                best_area = area
                best_peak = peak
                best_px = px
                best_py = py
                best_edges = edges
    out[COMPONENTS] = count
    if best_label == 0:
        return out

    radius = math.sqrt(best_area / math.pi)
    r_in = 1.3 * radius + 2.0
    r_out = r_in + 4.0
    r_in2 = r_in * r_in
    r_out2 = r_out * r_out
    n_ring = 0
    y_lo = max(0, int(best_cy - r_out))
    y_hi = min(h, int(best_cy + r_out) + 2)
    x_lo = max(0, int(best_cx - r_out))
    x_hi = min(w, int(best_cx + r_out) + 2)
    ring = np.empty(max(1, (y_hi - y_lo) * (x_hi - x_lo)))
    for y in range(y_lo, y_hi):
        dy2 = (y - best_cy) * (y - best_cy)
        for x in range(x_lo, x_hi):
            d2 = (x - best_cx) * (x - best_cx) + dy2
            if r_in2 <= d2 <= r_out2 and labels[y, x] == 0:
                ring[n_ring] = sign * roi[y, x]
                n_ring += 1
    if n_ring >= 8:
        back = np.median(ring[:n_ring])
        noise = 1.2533 * np.mean(np.abs(ring[:n_ring] - back))  # mean absolute deviation, scaled to sigma
    else:
        back = 2.0 * threshold - best_peak
        noise = 0.0

    total = 0.0
    n_peak = 0
    for y in range(max(0, best_py - 1), min(h, best_py + 2)):
        for x in range(max(0, best_px - 1), min(w, best_px + 2)):
            total += sign * roi[y, x]
            n_peak += 1
    peak = total / n_peak
    contrast = peak - back
    out[AREA] = best_area
    out[PEAK] = peak
    out[BACK] = back
    out[NOISE] = noise
    if contrast <= 0:
        return out

    low = back + low_fraction * contrast
    limit = 1.5 * radius + 3.0
    limit2 = limit * limit
    seen = np.zeros((h, w), np.uint8)
    seen[best_py, best_px] = 1
    stack[0] = best_py * w + best_px
    top = 1
    mass = 0.0
    mx = 0.0
    my = 0.0
    area_low = 0
    edges = best_edges
    while top > 0:
        top -= 1
        y = stack[top] // w
        x = stack[top] - y * w
        weight = sign * roi[y, x] - low
        mass += weight
        mx += weight * x
        my += weight * y
        area_low += 1
        edges |= _edge_bits(y, x, h, w)
        for dy in range(-1, 2):
            ny = y + dy
            if ny < 0 or ny >= h:
                continue
            for dx in range(-1, 2):
                nx = x + dx
                if nx < 0 or nx >= w or seen[ny, nx] != 0:
                    continue
                seen[ny, nx] = 1
                if sign * roi[ny, nx] > low and (nx - best_cx) ** 2 + (ny - best_cy) ** 2 <= limit2:
                    stack[top] = ny * w + nx
                    top += 1
    if mass <= 0:
        return out
    out[FOUND] = 1.0
    out[X] = mx / mass
    out[Y] = my / mass
    out[EDGES] = edges
    out[AREA_LOW] = area_low
    out[MASS] = mass
    return out
