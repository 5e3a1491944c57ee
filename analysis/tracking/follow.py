"""The tracker's per-frame rules, compiled: what it knows about the dot (a float vector) and how a fix is judged.

`DotTracker` keeps its reference appearance and motion in one `state` vector laid out by the constants
below, so that the steady case -- the dot found in its predicted window, accepted, learnt from -- is one
compiled call per frame (`follow`), with no Python objects made per frame. The Python tracker uses the same
functions for everything else (acquisition, re-acquisition, retries after a window cut the blob), so there
is one copy of each rule. Frames `follow` cannot settle alone it leaves untouched and returns FALLBACK.
"""

from __future__ import annotations

import math

import numpy as np

from labrig.analysis._jit import jit
from labrig.analysis.tracking import blob

# Layout of the state vector: the reference (what the dot looked like when last seen well), the motion so
# far, and the options the compiled step needs.
(AREA, CONTRAST, THRESHOLD, RADIUS, PLATEAU, NOISE, PLATEAU_NOISE, HAS_REF, LAST_X, LAST_Y, HAS_LAST, VEL_X, VEL_Y,
 SINCE_FIX, SIGN, LOW_FRACTION, SEARCH_HALF, MIN_QUALITY, TEMPLATE_N, BRIGHT_FRACTION) = range(20)
TEMPLATE = 20  # state[TEMPLATE:TEMPLATE + blob.SECTORS]: the dot's running edge-contrast template, per sector
STATE_SIZE = TEMPLATE + blob.SECTORS
REFERENCE = slice(AREA, HAS_REF)  # the reference's fields, in `_Reference` order

# Per-frame status codes, indexing STATUS_NAMES; FALLBACK means "left to the Python tracker".
OK, REACQUIRED, NOT_FOUND, LOW_QUALITY, AT_EDGE, COVERED, MISMATCH, JUMP = range(8)
STATUS_NAMES = ("ok", "reacquired", "not-found", "low-quality", "at-edge", "covered", "not-the-dot", "jump")
FALLBACK = -1
# Columns of the per-frame log: position (NaN unless found), quality, masked share of the edge, status code.
LOG_X, LOG_Y, LOG_QUALITY, LOG_MASKED, LOG_STATUS = range(5)
LOG_SIZE = 5

MAX_MASKED = 0.5  # a larger masked share of the measuring window rejects the frame (and see blob.MAX_DOT_MASKED)
# The edge test: a sector whose edge contrast (blob.edge_profile, in units of the dot's contrast) is this far
# from the dot's running template is covered or touched by something. Measured (bench/tracking_hard.py): JPEG
# quality 20 moves a sector by up to ~0.2, 40 % of the dot covered by a body-coloured object by ~1.
EDGE_TOLERANCE = 0.4
TEMPLATE_FRAMES = 10  # the template is the mean of the first fixes, then an exponential average with 1 / this
SNR_FULL = 10.0  # contrast / noise at which the signal-to-noise part of the quality saturates
MIN_AREA = 3


# Over-bright pixels (a glint) are those above the dot's plateau by this share of its contrast at least: JPEG
# ringing at quality 20 overshoots the plateau by up to ~15 % of the contrast, lossless noise by far less.
BRIGHT_FRACTION_LOSSLESS, BRIGHT_FRACTION_LOSSY = 0.1, 0.2


def new_state(sign: float, low_fraction: float, search_px: int | None, min_quality: float,
              lossy: bool = False) -> np.ndarray:
    """A state vector with no reference and no motion yet (`lossy`: the frames were compressed with loss)."""
    state = np.zeros(STATE_SIZE)
    state[BRIGHT_FRACTION] = BRIGHT_FRACTION_LOSSY if lossy else BRIGHT_FRACTION_LOSSLESS
    state[TEMPLATE:TEMPLATE + blob.SECTORS] = np.nan
    state[SIGN], state[LOW_FRACTION], state[MIN_QUALITY] = sign, low_fraction, min_quality
    state[SEARCH_HALF] = search_px // 2 if search_px else 0
    return state


@jit(**blob.KERNEL)
def plateau_margin(state, saturation):
    """How far above the dot's plateau a pixel is a foreign, brighter object; inf without a reference or for a
    near-saturated dot (`saturation` of the frame's type; a dark dot's signal saturates at 0)."""
    if state[HAS_REF] == 0:
        return np.inf
    limit = saturation if state[SIGN] > 0 else 0.0
    margin = max(6.0 * state[NOISE], 6.0 * state[PLATEAU_NOISE], state[BRIGHT_FRACTION] * state[CONTRAST])
    return np.inf if state[PLATEAU] + margin >= limit - 1.0 else margin


@jit(**blob.KERNEL)
def quality(result, state):
    """Quality in [0, 1]: signal-to-noise, and agreement of size and contrast with the reference."""
    contrast = result[blob.PEAK] - result[blob.BACK]
    if contrast <= 0:
        return 0.0
    noise = max(result[blob.NOISE], 1e-9 * abs(result[blob.PEAK]) + 1e-12)
    value = min(1.0, contrast / (SNR_FULL * noise))
    if state[HAS_REF] != 0:
        area, ref_area = result[blob.AREA], state[AREA]
        value *= min(area / ref_area, ref_area / area)
        value *= min(1.0, contrast / (0.5 * state[CONTRAST]))
    return value


@jit(**blob.KERNEL)
def predicted(state):
    """Where the motion so far puts the dot in the next frame."""
    steps = state[SINCE_FIX] + 1
    return state[LAST_X] + state[VEL_X] * steps, state[LAST_Y] + state[VEL_Y] * steps


@jit(**blob.KERNEL)
def verdict(result, state, check_motion):
    """Status of a measured blob: OK only if it is the dot -- size, contrast, an uncovered edge, the motion."""
    masked = result[blob.MASKED]
    if masked > MAX_MASKED or result[blob.RADIAL] == 0:
        return COVERED
    if state[TEMPLATE_N] > 0 and not edge_matches(result, state):
        return COVERED
    if state[HAS_REF] != 0:
        area_ratio = result[blob.AREA] / state[AREA]
        contrast_ratio = (result[blob.PEAK] - result[blob.BACK]) / state[CONTRAST]
        if (masked == 0 and not 0.55 <= area_ratio <= 1.8) or not 0.5 <= contrast_ratio <= 2.0:
            return MISMATCH
        if check_motion and state[HAS_LAST] != 0 and state[SINCE_FIX] < 3:
            px, py = predicted(state)
            if math.hypot(result[blob.X] - px, result[blob.Y] - py) > 0.6 * state[RADIUS] + 3.0:
                return JUMP
    if quality(result, state) < state[MIN_QUALITY]:
        return LOW_QUALITY
    return OK


@jit(**blob.KERNEL)
def edge_matches(result, state):
    """Whether every measurable sector of the dot's edge is within EDGE_TOLERANCE of its running template."""
    for k in range(blob.SECTORS):
        value, template = result[blob.EDGE + k], state[TEMPLATE + k]
        if math.isfinite(value) and math.isfinite(template) and abs(value - template) > EDGE_TOLERANCE:
            return False
    return True


@jit(**blob.KERNEL)
def _learn_edge(state, result, first):
    """Fold this fix's edge profile into the template: a plain mean over the first TEMPLATE_FRAMES, then an
    exponential average, so that slow changes (yaw, drift, defocus) are followed and a sudden one is not."""
    if first:
        state[TEMPLATE_N] = 0.0
    n = state[TEMPLATE_N]
    weight = 1.0 / min(n + 1.0, TEMPLATE_FRAMES)
    for k in range(blob.SECTORS):
        value = result[blob.EDGE + k]
        if not math.isfinite(value):
            continue
        template = state[TEMPLATE + k]
        state[TEMPLATE + k] = value if (n == 0 or not math.isfinite(template)) else \
            template + weight * (value - template)
    state[TEMPLATE_N] = n + 1.0


@jit(**blob.KERNEL)
def learn(state, result, first):
    """Follow slow changes of illumination and size; thresholds stay half-way between dot and surround."""
    contrast = result[blob.PEAK] - result[blob.BACK]
    area = result[blob.AREA]
    state[THRESHOLD] = result[blob.BACK] + 0.5 * contrast
    _learn_edge(state, result, first or state[HAS_REF] == 0)
    if first or state[HAS_REF] == 0:
        state[AREA], state[CONTRAST], state[RADIUS] = area, contrast, math.sqrt(area / math.pi)
        state[PLATEAU], state[NOISE], state[PLATEAU_NOISE] = result[blob.PLATEAU], result[blob.NOISE], \
            result[blob.PLATEAU_SIGMA]
        state[HAS_REF] = 1.0
        return
    state[AREA] = 0.9 * state[AREA] + 0.1 * area
    state[CONTRAST] = 0.9 * state[CONTRAST] + 0.1 * contrast
    state[PLATEAU] = 0.9 * state[PLATEAU] + 0.1 * result[blob.PLATEAU]
    state[NOISE] = 0.9 * state[NOISE] + 0.1 * result[blob.NOISE]
    state[PLATEAU_NOISE] = 0.9 * state[PLATEAU_NOISE] + 0.1 * result[blob.PLATEAU_SIGMA]
    state[RADIUS] = math.sqrt(state[AREA] / math.pi)


@jit(**blob.KERNEL)
def advance(state, found, x, y):
    """Take a frame's outcome into the motion: velocity from the last fix (if recent), or one more miss."""
    if not found:
        state[SINCE_FIX] += 1
        return
    if state[HAS_LAST] != 0 and state[SINCE_FIX] < 5:
        gap = state[SINCE_FIX] + 1
        state[VEL_X], state[VEL_Y] = (x - state[LAST_X]) / gap, (y - state[LAST_Y]) / gap
    else:
        state[VEL_X], state[VEL_Y] = 0.0, 0.0
    state[LAST_X], state[LAST_Y], state[HAS_LAST], state[SINCE_FIX] = x, y, 1.0, 0.0


@jit(**blob.KERNEL)
def half_window(state):
    """Half the side of the search window: from the dot's size (or the option), growing while the dot is lost."""
    if state[SEARCH_HALF] > 0:
        half = int(state[SEARCH_HALF])
    else:
        half = max(16, int(math.ceil(1.8 * state[RADIUS] + 6)))
    return int(half * min(1.0 + 0.5 * state[SINCE_FIX], 4.0))


@jit(**blob.KERNEL)
def record(log, row, found, x, y, value, masked, status):
    """Write one frame's outcome into the log (position NaN unless found)."""
    log[row, LOG_X] = x if found else np.nan
    log[row, LOG_Y] = y if found else np.nan
    log[row, LOG_QUALITY] = value
    log[row, LOG_MASKED] = masked
    log[row, LOG_STATUS] = status


@jit(**blob.KERNEL)
def follow(frame, state, saturation, log, row):
    """The steady case of one frame: measure the dot in its predicted window; when the blob lies wholly inside
    and is judged OK (then learnt from) or covered, update the state and the log's `row` and return the status;
    otherwise change nothing and return FALLBACK (re-measuring with retries and searching is the tracker's)."""
    px, py = predicted(state)
    half = half_window(state)
    h, w = frame.shape
    ix, iy = int(round(px)), int(round(py))
    x0, y0, x1, y1 = max(0, ix - half), max(0, iy - half), min(w, ix + half + 1), min(h, iy + half + 1)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return FALLBACK
    result = blob.measure_blob(frame[y0:y1, x0:x1], state[SIGN], state[THRESHOLD], state[LOW_FRACTION], px - x0,
                               py - y0, state[AREA], max(4.0, state[RADIUS]), MIN_AREA,
                               plateau_margin(state, saturation))
    if result[blob.FOUND] == 0 or result[blob.EDGES] != 0:
        return FALLBACK
    result[blob.X] += x0
    result[blob.Y] += y0
    result[blob.CX] += x0
    result[blob.CY] += y0
    status = verdict(result, state, True)
    if status != OK and status != COVERED:  # a rejected blob sends the tracker searching the whole frame
        return FALLBACK
    value = quality(result, state)
    found = status == OK
    if found and result[blob.MASKED] == 0:
        learn(state, result, False)
    advance(state, found, result[blob.X], result[blob.Y])
    record(log, row, found, result[blob.X], result[blob.Y], value, result[blob.MASKED], status)
    return status
