"""Sub-pixel localisation of one bright blob in a small window, compiled with numba.

`measure_blob` is the per-frame work of the tracker: label the pixels above a half-way threshold, pick the
component that best matches the prediction, estimate the local background from a ring around it, take the
grey-level-weighted centroid of the pixels above a low threshold as a first estimate, then refine it with
an un-thresholded centroid: signal minus a background plane, over a disk a little larger than the dot,
re-centred until it settles (trackpy's iterated centroid, without its cut-off). A threshold inside the
weights locks the centroid to the pixel grid by a few hundredths of a pixel; over a whole disk whose rim is
background there is no cut, and the bias against the sub-pixel phase is a few thousandths
(tests/test_tracking_phase.py). (A radial-symmetry centre, Parthasarathy 2012, was measured too: 2-4x the
bias on sharp 8-bit dots.) Pixels of other bright objects (glints), of the dot's component outside its disk
and brighter than the dot's plateau are masked with a 1 px margin; outside the dot they carry no weight, so
skipping them biases nothing, and a mask reaching into the dot itself fails the measurement (the tracker
reports the frame "covered" rather than a biased position).
"""

from __future__ import annotations

import math

import numpy as np

from labrig.analysis._jit import jit

# Layout of the result vector.
(FOUND, X, Y, AREA, PEAK, BACK, NOISE, EDGES, COMPONENTS, AREA_LOW, MASS, CX, CY, MASKED, RADIAL, PLATEAU,
 PLATEAU_SIGMA) = range(17)
RESULT_SIZE = 17
_SPECK_PX = 3  # components this small are sensor noise, not objects to mask
_COUNTED_LEVELS = 1024  # `_median` counts whole-number data spanning at most this many levels, else sorts
_MARGIN_PX = 1  # masked pixels are grown by this much (Chebyshev) to drop their soft edges too
# numba options of the tracking kernels: no GIL (the video is decoded on another thread meanwhile) and numpy's
# error model (no zero-division checks in the inner loops; every division here is guarded).
KERNEL = {"nogil": True, "error_model": "numpy"}
# Bits of result[EDGES]: which window borders the blob touches.
LEFT, RIGHT, TOP, BOTTOM = 1, 2, 4, 8


@jit(**KERNEL)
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


@jit(**KERNEL)
def measure_blob(roi, sign, threshold, low_fraction, pred_x, pred_y, ref_area, distance_scale, min_area,  # noqa: C901
                 plateau_margin=np.inf):
    """Locate the blob in `roi` (2-D, any numeric dtype) whose signal `sign * roi` exceeds `threshold`.

    The component chosen minimises distance-to-prediction / `distance_scale` plus |ln(area / ref_area)|
    (or minus ln(area) / 2 when `ref_area` is 0, preferring large blobs). Returns a float64 vector indexed
    by the module constants; result[FOUND] is 0 when no component of at least `min_area` pixels exists.
    Signal more than `plateau_margin` above the dot's plateau (the median of its inner disk in this frame,
    robust to a small glint on it) is brighter than the dot can be and is masked as a foreign object.
    """
    h, w = roi.shape
    sig = np.empty((h, w))  # sign * roi once, contiguous: every pass below reads it several times per pixel
    for y in range(h):
        for x in range(w):
            sig[y, x] = sign * roi[y, x]
    out = np.zeros(RESULT_SIZE)
    labels = np.zeros((h, w), np.int32)
    areas = np.empty(h * w + 1, np.int32)  # pixels per label (set for every label made)
    stack_y = np.empty(h * w, np.int32)  # rows and columns apart: a flat index costs a division per pixel
    stack_x = np.empty(h * w, np.int32)
    pixels_y = np.empty(h * w, np.int32)  # every labelled pixel, for the foreign-object mask
    pixels_x = np.empty(h * w, np.int32)
    n_pixels = 0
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
            if labels[y0, x0] != 0 or sig[y0, x0] <= threshold:
                continue
            count += 1
            labels[y0, x0] = count
            stack_y[0] = y0
            stack_x[0] = x0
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
                y = stack_y[top]
                x = stack_x[top]
                pixels_y[n_pixels] = y
                pixels_x[n_pixels] = x
                n_pixels += 1
                value = sig[y, x]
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
                        if sig[ny, nx] > threshold:
                            labels[ny, nx] = count
                            stack_y[top] = ny
                            stack_x[top] = nx
                            top += 1
            areas[count] = area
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
                ring[n_ring] = sig[y, x]
                n_ring += 1
    if n_ring >= 8:
        back = _median(ring, n_ring)
        deviation = 0.0
        for k in range(n_ring):  # np.mean(np.abs(ring[:n_ring] - back)), in numba's order, without temporaries
            deviation += abs(ring[k] - back)
        noise = 1.2533 * (deviation / n_ring)  # mean absolute deviation, scaled to sigma
    else:
        back = 2.0 * threshold - best_peak
        noise = 0.0

    total = 0.0
    n_peak = 0
    for y in range(max(0, best_py - 1), min(h, best_py + 2)):
        for x in range(max(0, best_px - 1), min(w, best_px + 2)):
            total += sig[y, x]
            n_peak += 1
    peak = total / n_peak
    inner = max(1.0, radius - 1.5)
    values = np.empty((2 * int(inner) + 3) ** 2)
    n_inner = 0
    for y in range(max(0, int(best_cy - inner) - 1), min(h, int(best_cy + inner) + 2)):
        for x in range(max(0, int(best_cx - inner) - 1), min(w, int(best_cx + inner) + 2)):
            if (x - best_cx) ** 2 + (y - best_cy) ** 2 <= inner * inner:
                values[n_inner] = sig[y, x]
                n_inner += 1
    out[PLATEAU] = _median(values, n_inner) if n_inner > 0 else peak
    # the plateau's own scatter (shot noise makes a bright dot noisier than its dark surround); the deviations
    # are doubled to whole numbers (a median of 8-bit values ends in .0 or .5) so that `_median` counts them
    for k in range(n_inner):
        values[k] = 2.0 * abs(values[k] - out[PLATEAU])
    out[PLATEAU_SIGMA] = 0.5 * 1.4826 * _median(values, n_inner) if n_inner > 0 else 0.0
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
    stack_y[0] = best_py
    stack_x[0] = best_px
    top = 1
    mass = 0.0
    mx = 0.0
    my = 0.0
    area_low = 0
    edges = best_edges
    while top > 0:
        top -= 1
        y = stack_y[top]
        x = stack_x[top]
        weight = sig[y, x] - low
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
                if sig[ny, nx] > low and (nx - best_cx) ** 2 + (ny - best_cy) ** 2 <= limit2:
                    stack_y[top] = ny
                    stack_x[top] = nx
                    top += 1
    if mass <= 0:
        return out
    out[FOUND] = 1.0
    out[CX] = mx / mass
    out[CY] = my / mass
    out[EDGES] = edges
    out[AREA_LOW] = area_low
    out[MASS] = mass
    ref_radius = math.sqrt(ref_area / math.pi) if ref_area > 0 else radius
    window = max(ref_radius + 2.5, math.sqrt(area_low / math.pi) + 2.0)
    x, y, masked, ok = _symmetric_centre(sig, 1.0, labels, areas, best_label, mx / mass, my / mass, ref_radius, window,
                                         out[PLATEAU] + plateau_margin, pixels_y[:n_pixels], pixels_x[:n_pixels],
                                         threshold)
    out[X] = x
    out[Y] = y
    out[MASKED] = masked
    out[RADIAL] = ok
    return out


@jit(**KERNEL)
def _median(values, n):
    """np.median of values[:n], by counting when they are whole numbers over at most _COUNTED_LEVELS levels
    (8-bit pixels, and twice their deviations from a median): exact, and linear rather than a sort."""
    if n == 0:
        return np.nan
    low = high = values[0]
    for k in range(n):
        v = values[k]
        if v != math.floor(v):
            return np.median(values[:n])
        low = min(low, v)
        high = max(high, v)
    levels = int(high - low) + 1
    if levels > _COUNTED_LEVELS:
        return np.median(values[:n])
    counts = np.zeros(levels, np.int32)
    for k in range(n):
        counts[int(values[k] - low)] += 1
    lower_rank, upper_rank = (n - 1) // 2, n // 2  # the two middle ranks (equal for odd n)
    seen = 0
    lower = -1
    for level in range(levels):
        seen += counts[level]
        if lower < 0 and seen > lower_rank:
            lower = level
        if seen > upper_rank:
            return low + 0.5 * (lower + level)
    return np.nan


@jit(**KERNEL)
def _mirror_in(labels, label, mx, my):
    """Whether a pixel within one of (mx, my) belongs to component `label` (rounding slack of the mirror)."""
    h, w = labels.shape
    ix, iy = int(round(mx)), int(round(my))
    for y in range(max(0, iy - 1), min(h, iy + 2)):
        for x in range(max(0, ix - 1), min(w, ix + 2)):
            if labels[y, x] == label:
                return True
    return False


@jit(**KERNEL)
def _bright_pair(roi, sign, x, y, limit):
    """Whether pixel (x, y) and one of its 8 neighbours are both above `limit`: an object, not one noisy pixel."""
    if sign * roi[y, x] <= limit:
        return False
    h, w = roi.shape
    for yy in range(max(0, y - 1), min(h, y + 2)):
        for xx in range(max(0, x - 1), min(w, x + 2)):
            if (yy != y or xx != x) and sign * roi[yy, xx] > limit:
                return True
    return False


@jit(**KERNEL)
def _foreign_mask(roi, sign, labels, areas, label, cx, cy, radius, plateau_limit, reach, pixels_y, pixels_x,
                  threshold):
    """Pixels within `reach` of (cx, cy) that are not the dot, grown by the margin: other components (of
    more than `_SPECK_PX` pixels; smaller ones are noise on the dot's edge),
    over-bright pixels, and parts of the dot's component beyond its radius whose mirror image through the
    centre is not in the component (a glint touching the dot is a one-sided bump; motion blur stretches the
    dot symmetrically and is kept). Returns (mask, any pixel masked).

    `pixels_y`, `pixels_x` are the labelled pixels (above `threshold`). With `plateau_limit` at or above the
    threshold an over-bright pixel is labelled too, so only they can be seeds and only they are visited (in any
    order: the mask is their union); otherwise every pixel of the box is.
    """
    h, w = roi.shape
    limit2 = (radius + 1.5) ** 2
    y0, y1 = max(0, int(cy - reach) - 1), min(h, int(cy + reach) + 2)
    x0, x1 = max(0, int(cx - reach) - 1), min(w, int(cx + reach) + 2)
    seeds = np.empty(max(1, (y1 - y0) * (x1 - x0)), np.int32)
    n_seeds = 0
    only_labelled = plateau_limit >= threshold
    for k in range(len(pixels_y) if only_labelled else (y1 - y0) * (x1 - x0)):
        if only_labelled:
            y = pixels_y[k]
            x = pixels_x[k]
            if y < y0 or y >= y1 or x < x0 or x >= x1:
                continue
        else:
            y = y0 + k // (x1 - x0)
            x = x0 + k % (x1 - x0)
        lab = labels[y, x]
        if (lab != 0 and lab != label and areas[lab] > _SPECK_PX) or _bright_pair(roi, sign, x, y, plateau_limit) or \
                (lab == label and (x - cx) ** 2 + (y - cy) ** 2 > limit2
                 and not _mirror_in(labels, label, 2 * cx - x, 2 * cy - y)):
            seeds[n_seeds] = y * w + x
            n_seeds += 1
    mask = np.zeros((h, w) if n_seeds else (1, 1), np.uint8)
    for k in range(n_seeds):
        y = seeds[k] // w
        x = seeds[k] - y * w
        for yy in range(max(0, y - _MARGIN_PX), min(h, y + _MARGIN_PX + 1)):
            for xx in range(max(0, x - _MARGIN_PX), min(w, x + _MARGIN_PX + 1)):
                mask[yy, xx] = 1
    return mask, n_seeds > 0


@jit(**KERNEL)
def _plane(roi, sign, mask, any_mask, cx, cy, r_in, r_out):
    """Least-squares plane b0 + bx (x - cx) + by (y - cy) through the unmasked ring r_in..r_out; None if too few."""
    h, w = roi.shape
    s0 = sx = sy = sxx = syy = sxy = v0 = vx = vy = 0.0
    for y in range(max(0, int(cy - r_out) - 1), min(h, int(cy + r_out) + 2)):
        for x in range(max(0, int(cx - r_out) - 1), min(w, int(cx + r_out) + 2)):
            dx, dy = x - cx, y - cy
            d2 = dx * dx + dy * dy
            if d2 < r_in * r_in or d2 > r_out * r_out or (any_mask and mask[y, x]):
                continue
            v = sign * roi[y, x]
            s0 += 1.0
            sx += dx
            sy += dy
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
            v0 += v
            vx += v * dx
            vy += v * dy
    if s0 < 12:
        return False, 0.0, 0.0, 0.0
    # Cramer's rule on the symmetric 3x3 normal equations (a LAPACK call costs more than the whole fit)
    c00, c01, c02 = sxx * syy - sxy * sxy, sxy * sy - sx * syy, sx * sxy - sxx * sy
    det = s0 * c00 + sx * c01 + sy * c02
    if abs(det) < 1e-9 * s0 ** 3:
        return True, v0 / s0, 0.0, 0.0
    c11, c12, c22 = s0 * syy - sy * sy, sx * sy - s0 * sxy, s0 * sxx - sx * sx
    b0 = (c00 * v0 + c01 * vx + c02 * vy) / det
    bx = (c01 * v0 + c11 * vx + c12 * vy) / det
    by = (c02 * v0 + c12 * vx + c22 * vy) / det
    return True, b0, bx, by


@jit(**KERNEL)
def _symmetric_centre(roi, sign, labels, areas, label, cx, cy, radius, window, plateau_limit,  # noqa: C901
                      pixels_y, pixels_x, threshold):
    """Background-subtracted centroid over a disk of radius `window`, iterated, with foreign pixels masked.

    The background is a plane fitted to a ring outside the window; its relative slope is taken as the
    illumination's (vignetting), which scales the dot too, so the weights are divided by it. Masked pixels outside
    the dot (background, no weight) are skipped; a mask reaching into the dot itself (within radius + 0.5) fails
    the measurement, since no centroid is unbiased then.
    Returns (x, y, masked fraction, converged).
    """
    h, w = roi.shape
    x, y = cx, cy
    masked_fraction = 0.0
    # one mask for all iterations: its disk rule has 1.5 px of slack and the centre moves far less
    mask, any_mask = _foreign_mask(roi, sign, labels, areas, label, x, y, radius, plateau_limit, window + 6.0, pixels_y,
                                   pixels_x, threshold)
    # one background plane too, about the first centre: re-centring moves the ring by far less than its width
    ok, p0, bx, by = _plane(roi, sign, mask, any_mask, x, y, window + 1.0, window + 4.0)
    if not ok:
        return cx, cy, 1.0, 0.0
    kx, ky = (bx / p0, by / p0) if abs(p0) > 1e-9 else (0.0, 0.0)
    for _ in range(4):
        b0 = p0 + bx * (x - cx) + by * (y - cy)
        mass = mx = my = 0.0
        n_all = 0
        n_masked = 0
        n_inner = 0
        w2 = window * window
        inner2 = (radius + 0.5) ** 2
        for j in range(max(0, int(y - window) - 1), min(h, int(y + window) + 2)):
            for i in range(max(0, int(x - window) - 1), min(w, int(x + window) + 2)):
                dx, dy = i - x, j - y
                if dx * dx + dy * dy > w2:
                    continue
                n_all += 1
                if any_mask and mask[j, i]:
                    n_masked += 1
                    if dx * dx + dy * dy <= inner2:
                        n_inner += 1
                    continue  # outside the dot this pixel is background, of no weight: skipping it biases nothing
                # the surround's slope is read as illumination (vignetting) that scales the dot as well
                weight = (sign * roi[j, i] - (b0 + bx * dx + by * dy)) / max(0.5, 1.0 + kx * dx + ky * dy)
                mass += weight
                mx += weight * dx
                my += weight * dy
        masked_fraction = n_masked / n_all if n_all > 0 else 1.0
        if n_inner > 0:
            return cx, cy, masked_fraction, 0.0  # something covers the dot itself: no unbiased measurement
        if mass <= 0 or masked_fraction > 0.75:
            return cx, cy, masked_fraction, 0.0
        nx, ny = x + mx / mass, y + my / mass
        if math.hypot(nx - cx, ny - cy) > 0.5 * radius + 1.0:
            return cx, cy, masked_fraction, 0.0
        step = math.hypot(nx - x, ny - y)
        x, y = nx, ny
        if step < 1e-3:  # the next step would be ~10x smaller still
            break
    return x, y, masked_fraction, 1.0
