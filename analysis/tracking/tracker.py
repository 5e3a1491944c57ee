"""Follow the painted dot frame by frame: acquire, predict, localise in a small window, re-acquire when lost.

One `DotTracker` per video; feed it frames in order with `update(frame)`. After the first fix the work per
frame is one small-window measurement (tens of microseconds); the full-frame search runs only to acquire the
dot and when it is lost. A frame whose fix is doubtful is reported lost with a status, never guessed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.tracking import blob
from labrig.analysis.tracking.detect import Candidate, find_candidates
from labrig.analysis.tracking.options import TrackOptions

# Per-frame status values.
OK = "ok"
REACQUIRED = "reacquired"
NOT_FOUND = "not-found"
LOW_QUALITY = "low-quality"
AT_EDGE = "at-edge"
COVERED = "covered"  # another bright object covers too much of the dot's edge to measure it unbiased
MISMATCH = "not-the-dot"  # a blob was there, but its size or contrast does not match the dot's
JUMP = "jump"  # a dot-like blob too far from where the motion so far puts the dot
FOUND_STATUSES = (OK, REACQUIRED)
REJECTED_STATUSES = (NOT_FOUND, LOW_QUALITY, AT_EDGE, COVERED, MISMATCH, JUMP)
MASKED_FLAG = "masked"  # found, with pixels of another bright object masked out of the measurement

_MAX_MASKED = 0.3  # a larger masked share of the edge annulus rejects the frame
_AMBIGUOUS_RATIO = 0.5  # a second candidate this plausible (mass ratio) makes the first frame ambiguous

_SNR_FULL = 10.0  # contrast / noise at which the signal-to-noise part of the quality saturates
_MIN_AREA = 3


class Fix(NamedTuple):
    """The tracker's answer for one frame; x, y are NaN unless `found`; `masked` is the share of the edge masked."""

    found: bool
    x: float
    y: float
    quality: float
    status: str
    masked: float = 0.0


class AmbiguousDot(AnalysisError):
    """Two or more plausible dots where the dot is acquired: the tracker will not guess which one."""


@dataclass
class _Reference:
    """What the dot looked like when last seen well: drives thresholds, gates and window size."""

    area: float
    contrast: float
    threshold: float
    radius: float
    plateau: float
    noise: float
    plateau_noise: float  # scatter on the dot itself: shot noise makes it larger than the surround's

    def plateau_margin(self, saturation: float) -> float:
        """How far above the dot's plateau a pixel is a foreign, brighter object; inf for a near-saturated dot."""
        margin = max(6.0 * self.noise, 6.0 * self.plateau_noise, 0.1 * self.contrast)
        return math.inf if self.plateau + margin >= saturation - 1.0 else margin


_LOST = Fix(False, math.nan, math.nan, 0.0, NOT_FOUND)


class DotTracker:
    """Stateful tracker of one dot; `update(frame)` returns a `Fix` for each frame in order."""

    def __init__(self, options: TrackOptions | None = None) -> None:
        self.options = options or TrackOptions()
        self.sign = 1.0 if self.options.polarity == "bright" else -1.0
        self.reference: _Reference | None = None
        self.reacquisitions = 0
        self.frames_seen = -1  # index of the frame being processed
        self._last: tuple[float, float] | None = None
        self._velocity = (0.0, 0.0)
        self._since_fix = 0
        self._template: np.ndarray | None = None
        self._anchor = (0.0, 0.0)
        self._shape: tuple[int, int] | None = None
        self.notes: list[str] = []  # what the caller should hear about how the dot was chosen

    @property
    def dot_radius_px(self) -> float | None:
        """Radius of the dot as measured (from its area at the half-way threshold), once acquired."""
        return self.reference.radius if self.reference else None

    def update(self, frame: np.ndarray) -> Fix:
        """Locate the dot in the next frame."""
        if frame.ndim != 2:
            raise ValueError("DotTracker needs 2-D grey frames")
        self._shape = frame.shape
        self.frames_seen += 1
        if self.reference is None:
            fix = self._acquire(frame)
        else:
            fix = self._follow(frame) if self.options.method == "centroid" else self._follow_template(frame)
            if not fix.found and fix.status not in (AT_EDGE, COVERED):  # a covered dot is there: no search
                again = self._reacquire(frame)
                if again.found:
                    fix = again
                    self.reacquisitions += 1
        self._advance(fix)
        return fix

    # -- state -------------------------------------------------------------------------------------------

    def _advance(self, fix: Fix) -> None:
        if not fix.found:
            self._since_fix += 1
            return
        if self._last is not None and self._since_fix < 5:
            gap = self._since_fix + 1
            self._velocity = ((fix.x - self._last[0]) / gap, (fix.y - self._last[1]) / gap)
        else:
            self._velocity = (0.0, 0.0)
        self._last = (fix.x, fix.y)
        self._since_fix = 0

    def _predicted(self) -> tuple[float, float]:
        assert self._last is not None
        steps = self._since_fix + 1
        return self._last[0] + self._velocity[0] * steps, self._last[1] + self._velocity[1] * steps

    def _half_window(self) -> int:
        assert self.reference is not None
        if self.options.search_px:
            half = self.options.search_px // 2
        else:
            half = max(16, int(math.ceil(1.8 * self.reference.radius + 6)))
        growth = min(1.0 + 0.5 * self._since_fix, 4.0)
        return int(half * growth)

    def _window(self, cx: float, cy: float, half: int) -> tuple[int, int, int, int]:
        assert self._shape is not None
        h, w = self._shape
        x0, y0 = max(0, int(round(cx)) - half), max(0, int(round(cy)) - half)
        x1, y1 = min(w, int(round(cx)) + half + 1), min(h, int(round(cy)) + half + 1)
        return x0, y0, x1, y1

    def _touches_frame(self, edges: int, window: tuple[int, int, int, int]) -> tuple[bool, bool]:
        """(touches the frame border, touches an inner window border) for a blob's edge bits."""
        if edges == 0:
            return False, False
        assert self._shape is not None
        h, w = self._shape
        x0, y0, x1, y1 = window
        at_frame = ((edges & blob.LEFT and x0 == 0) or (edges & blob.RIGHT and x1 == w)
                    or (edges & blob.TOP and y0 == 0) or (edges & blob.BOTTOM and y1 == h))
        inner = ((edges & blob.LEFT and x0 > 0) or (edges & blob.RIGHT and x1 < w)
                 or (edges & blob.TOP and y0 > 0) or (edges & blob.BOTTOM and y1 < h))
        return bool(at_frame), bool(inner)

    # -- measuring ---------------------------------------------------------------------------------------

    def _measure(self, frame: np.ndarray, cx: float, cy: float, half: int, threshold: float,
                 ref_area: float, retry: bool = True) -> tuple[list[float], tuple[int, int, int, int], str]:
        """Measure the blob near (cx, cy); returns (result values in frame coords, window, status)."""
        distance_scale = max(4.0, self.reference.radius) if self.reference else 8.0
        for _ in range(2 if retry else 1):
            window = self._window(cx, cy, half)
            x0, y0, x1, y1 = window
            if x1 - x0 < 3 or y1 - y0 < 3:
                return [0.0] * blob.RESULT_SIZE, window, NOT_FOUND
            roi = frame[y0:y1, x0:x1]
            result = blob.measure_blob(roi, self.sign, threshold, self.options.low_fraction, cx - x0, cy - y0,
                                       ref_area, distance_scale, _MIN_AREA,
                                       self._margin(frame)
                                       ).tolist()  # Python floats are faster here
            if result[blob.FOUND] == 0:
                return result, window, NOT_FOUND
            result[blob.X] += x0
            result[blob.Y] += y0
            result[blob.CX] += x0
            result[blob.CY] += y0
            at_frame, inner = self._touches_frame(int(result[blob.EDGES]), window)
            if at_frame:
                return result, window, AT_EDGE
            if not inner:
                return result, window, OK
            cx, cy = result[blob.X], result[blob.Y]  # a poor prediction cut the blob: centre on it and retry
        return result, window, NOT_FOUND

    def _margin(self, frame: np.ndarray) -> float:
        if self.reference is None:
            return math.inf
        saturation = 255.0 if frame.dtype == np.uint8 else 65535.0 if frame.dtype == np.uint16 else math.inf
        return self.reference.plateau_margin(saturation if self.sign > 0 else 0.0)

    def _quality(self, result: list[float]) -> float:
        """Quality in [0, 1]: signal-to-noise, and agreement of size and contrast with the reference."""
        contrast = result[blob.PEAK] - result[blob.BACK]
        if contrast <= 0:
            return 0.0
        noise = max(result[blob.NOISE], 1e-9 * abs(result[blob.PEAK]) + 1e-12)
        quality = min(1.0, contrast / (_SNR_FULL * noise))
        if self.reference is not None:
            area, ref_area = result[blob.AREA], self.reference.area
            quality *= min(area / ref_area, ref_area / area)
            quality *= min(1.0, contrast / (0.5 * self.reference.contrast))
        return quality

    def _accept(self, result: list[float], status: str, check_motion: bool = True) -> Fix:
        """A fix only for a blob that is the dot: its size, contrast, an uncovered edge and the motion so far."""
        quality = self._quality(result)
        masked = result[blob.MASKED]
        if status != OK:
            return Fix(False, math.nan, math.nan, quality, status, masked)
        if masked > _MAX_MASKED or result[blob.RADIAL] == 0:
            return Fix(False, math.nan, math.nan, quality, COVERED, masked)
        ref = self.reference
        if ref is not None:
            area_ratio = result[blob.AREA] / ref.area
            contrast_ratio = (result[blob.PEAK] - result[blob.BACK]) / ref.contrast
            if (masked == 0 and not 0.55 <= area_ratio <= 1.8) or not 0.5 <= contrast_ratio <= 2.0:
                return Fix(False, math.nan, math.nan, quality, MISMATCH, masked)
            if check_motion and self._last is not None and self._since_fix < 3:
                px, py = self._predicted()
                if math.hypot(result[blob.X] - px, result[blob.Y] - py) > 0.6 * ref.radius + 3.0:
                    return Fix(False, math.nan, math.nan, quality, JUMP, masked)
        if quality < self.options.min_quality:
            return Fix(False, math.nan, math.nan, quality, LOW_QUALITY, masked)
        if masked == 0:
            self._learn(result)
        return Fix(True, result[blob.X], result[blob.Y], quality, OK, masked)

    def _learn(self, result: list[float], first: bool = False) -> None:
        """Follow slow changes of illumination and size; thresholds stay half-way between dot and surround."""
        contrast = result[blob.PEAK] - result[blob.BACK]
        threshold = result[blob.BACK] + 0.5 * contrast
        area = result[blob.AREA]
        if first or self.reference is None:
            self.reference = _Reference(area, contrast, threshold, math.sqrt(area / math.pi), result[blob.PLATEAU],
                                        result[blob.NOISE], result[blob.PLATEAU_SIGMA])
            return
        ref = self.reference
        ref.threshold = threshold
        ref.area = 0.9 * ref.area + 0.1 * area
        ref.contrast = 0.9 * ref.contrast + 0.1 * contrast
        ref.plateau = 0.9 * ref.plateau + 0.1 * result[blob.PLATEAU]
        ref.noise = 0.9 * ref.noise + 0.1 * result[blob.NOISE]
        ref.plateau_noise = 0.9 * ref.plateau_noise + 0.1 * result[blob.PLATEAU_SIGMA]
        ref.radius = math.sqrt(ref.area / math.pi)

    # -- acquiring ---------------------------------------------------------------------------------------

    def _local_threshold(self, frame: np.ndarray, cx: float, cy: float, half: int) -> float:
        x0, y0, x1, y1 = self._window(cx, cy, half)
        signal = self.sign * frame[y0:y1, x0:x1].astype(np.float32)
        return 0.5 * (float(np.median(signal)) + float(signal.max()))

    def _try_acquire_at(self, frame: np.ndarray, cx: float, cy: float, half: int) -> Fix:
        fix, refined = self._probe_at(frame, cx, cy, half)
        if fix.found:
            self._commit(frame, refined)
        return fix

    def _commit(self, frame: np.ndarray, refined: list[float]) -> None:
        """Take the probed blob as the dot: learn its appearance (and cut the template)."""
        self._learn(refined, first=True)
        if self.options.method == "template":
            self._cut_template(frame, refined[blob.X], refined[blob.Y])

    def _probe_at(self, frame: np.ndarray, cx: float, cy: float, half: int, area: float = 0.0
                  ) -> tuple[Fix, list[float]]:
        """Measure a possible dot near (cx, cy) (of about `area` px, 0 if unknown) without adopting it."""
        threshold = self._local_threshold(frame, cx, cy, half)
        result, _, status = self._measure(frame, cx, cy, half, threshold, area)
        if status != OK:
            return Fix(False, math.nan, math.nan, self._quality(result), status), result
        hint = self.options.dot_radius_px
        if hint is not None:
            plausible = 0.25 <= result[blob.AREA] / (math.pi * hint * hint) <= 4.0
        else:
            plausible = result[blob.AREA] >= math.pi * self.options.min_dot_radius_px ** 2
        if not plausible:
            return Fix(False, math.nan, math.nan, 0.0, NOT_FOUND), result
        contrast = result[blob.PEAK] - result[blob.BACK]
        refined, _, status = self._measure(frame, result[blob.CX], result[blob.CY], half,
                                           result[blob.BACK] + 0.5 * contrast, result[blob.AREA])
        if status != OK:
            return Fix(False, math.nan, math.nan, self._quality(refined), status), refined
        if refined[blob.MASKED] > _MAX_MASKED or refined[blob.RADIAL] == 0:
            return Fix(False, math.nan, math.nan, self._quality(refined), COVERED, refined[blob.MASKED]), refined
        quality = self._quality(refined)
        if quality < self.options.min_quality:
            return Fix(False, math.nan, math.nan, quality, LOW_QUALITY), refined
        return Fix(True, float(refined[blob.X]), float(refined[blob.Y]), quality, OK, refined[blob.MASKED]), refined

    def _acquire(self, frame: np.ndarray) -> Fix:
        opts = self.options
        if opts.seed is not None and self._last is None:
            radius = opts.dot_radius_px or 8.0
            return self._try_acquire_at(frame, opts.seed[0], opts.seed[1], max(24, int(3 * radius + 8)))
        radius_cap = opts.dot_radius_px * 1.6 if opts.dot_radius_px else opts.max_dot_radius_px
        candidates = find_candidates(frame, self.sign, radius_cap, opts.dot_radius_px, opts.roi,
                                     min_radius_px=opts.min_dot_radius_px)
        best = _LOST
        plausible: list[tuple[Candidate, Fix, list[float]]] = []
        for candidate in candidates[:4]:
            half = max(16, int(math.ceil(2.5 * math.sqrt(candidate.area / math.pi) + 8)))
            fix, refined = self._probe_at(frame, candidate.x, candidate.y, half, candidate.area)
            if fix.found:
                plausible.append((candidate, fix, refined))
            elif fix.status == AT_EDGE and not plausible:
                best = fix
        if not plausible:
            return best
        first = plausible[0]
        rivals = [p for p in plausible[1:] if p[0].mass >= _AMBIGUOUS_RATIO * first[0].mass
                  and math.hypot(p[1].x - first[1].x, p[1].y - first[1].y) > 2 * first[0].area ** 0.5]
        if rivals:
            first = self._resolve_ambiguity([first] + rivals)
        self._commit(frame, first[2])
        return first[1]

    def _resolve_ambiguity(self, plausible: list[tuple[Candidate, Fix, list[float]]]
                           ) -> tuple[Candidate, Fix, list[float]]:
        """The plausible dot nearest the bench's expected dot position; without one, `AmbiguousDot`."""
        where = " and ".join(f"({p[1].x:.0f}, {p[1].y:.0f})" for p in plausible)
        expected = self.options.expected_dot_px
        if expected is None:
            raise AmbiguousDot(f"{len(plausible)} plausible dots in frame {self.frames_seen} at {where} px — give "
                               "--seed X,Y near the dot (or the bench's expected dot position) to choose one")
        chosen = min(plausible, key=lambda p: math.hypot(p[1].x - expected[0], p[1].y - expected[1]))
        self.notes.append(f"{len(plausible)} plausible dots in frame {self.frames_seen} at {where} px; took the one "
                          f"at ({chosen[1].x:.0f}, {chosen[1].y:.0f}), nearest the bench's expected dot position "
                          f"({expected[0]:g}, {expected[1]:g})")
        return chosen

    def _reacquire(self, frame: np.ndarray) -> Fix:
        """Full-frame search for a blob that matches the reference in size and contrast."""
        ref = self.reference
        assert ref is not None
        candidates = find_candidates(frame, self.sign, max(ref.radius * 2.0, 4.0), ref.radius, self.options.roi)
        half = max(16, int(math.ceil(2.5 * ref.radius + 6)))
        for candidate in candidates[:3]:
            result, _, status = self._measure(frame, candidate.x, candidate.y, half, ref.threshold, ref.area)
            if status != OK or not (0.5 <= result[blob.AREA] / ref.area <= 2.0):
                continue
            if result[blob.PEAK] - result[blob.BACK] < 0.5 * ref.contrast:
                continue
            if self.options.method == "template":
                fix = self._match_template(frame, result[blob.X], result[blob.Y])
            else:
                fix = self._accept(result, OK, check_motion=False)
            if fix.found:
                return Fix(True, fix.x, fix.y, fix.quality, REACQUIRED, fix.masked)
        return _LOST

    # -- following ---------------------------------------------------------------------------------------

    def _follow(self, frame: np.ndarray) -> Fix:
        ref = self.reference
        assert ref is not None and self._last is not None
        steps = self._since_fix + 1
        px = self._last[0] + self._velocity[0] * steps
        py = self._last[1] + self._velocity[1] * steps
        half = self._half_window()
        h, w = frame.shape
        ix, iy = int(round(px)), int(round(py))
        x0, y0, x1, y1 = max(0, ix - half), max(0, iy - half), min(w, ix + half + 1), min(h, iy + half + 1)
        if x1 - x0 >= 3 and y1 - y0 >= 3:  # the common case, kept free of helper calls: blob wholly inside
            result = blob.measure_blob(frame[y0:y1, x0:x1], self.sign, ref.threshold, self.options.low_fraction,
                                       px - x0, py - y0, ref.area, max(4.0, ref.radius), _MIN_AREA,
                                       self._margin(frame)).tolist()
            if result[blob.FOUND] and result[blob.EDGES] == 0:
                result[blob.X] += x0
                result[blob.Y] += y0
                result[blob.CX] += x0
                result[blob.CY] += y0
                return self._accept(result, OK)
        result, _, status = self._measure(frame, px, py, half, ref.threshold, ref.area)
        return self._accept(result, status)

    def _cut_template(self, frame: np.ndarray, x: float, y: float) -> None:
        assert self.reference is not None
        half = max(4, int(math.ceil(1.8 * self.reference.radius)))
        ix, iy = int(round(x)), int(round(y))
        h, w = frame.shape
        if ix - half < 0 or iy - half < 0 or ix + half + 1 > w or iy + half + 1 > h:
            self._template = None
            return
        self._template = frame[iy - half:iy + half + 1, ix - half:ix + half + 1].astype(np.float32)
        self._anchor = (x - (ix - half), y - (iy - half))

    def _follow_template(self, frame: np.ndarray) -> Fix:
        px, py = self._predicted()
        return self._match_template(frame, px, py)

    def _match_template(self, frame: np.ndarray, px: float, py: float) -> Fix:
        """Normalised cross-correlation around (px, py) with a 3-point parabolic sub-pixel peak."""
        if self._template is None or self.reference is None:
            return _LOST
        t_half = self._template.shape[0] // 2
        half = t_half + max(8, int(math.ceil(1.5 * self.reference.radius + 4))) * (1 + min(self._since_fix, 3))
        x0, y0, x1, y1 = self._window(px - self._anchor[0] + t_half, py - self._anchor[1] + t_half, half)
        if x1 - x0 < self._template.shape[1] + 2 or y1 - y0 < self._template.shape[0] + 2:
            return Fix(False, math.nan, math.nan, 0.0, AT_EDGE)
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        if self.sign < 0:
            roi = -roi
        template = self._template if self.sign > 0 else -self._template
        score = cv2.matchTemplate(roi, template, cv2.TM_CCOEFF_NORMED)
        _, best, _, (mx, my) = cv2.minMaxLoc(score)
        rows, cols = score.shape
        quality = float(max(0.0, best))
        if mx == 0 or my == 0 or mx == cols - 1 or my == rows - 1:
            assert self._shape is not None
            h, w = self._shape
            at_frame = (mx == 0 and x0 == 0) or (my == 0 and y0 == 0) or (mx == cols - 1 and x1 == w) \
                or (my == rows - 1 and y1 == h)
            return Fix(False, math.nan, math.nan, quality, AT_EDGE if at_frame else NOT_FOUND)
        if quality < max(self.options.min_quality, 0.5):
            return Fix(False, math.nan, math.nan, quality, LOW_QUALITY)
        dx = _parabola_peak(score[my, mx - 1], best, score[my, mx + 1])
        dy = _parabola_peak(score[my - 1, mx], best, score[my + 1, mx])
        return Fix(True, x0 + mx + dx + self._anchor[0], y0 + my + dy + self._anchor[1], quality, OK)


def _parabola_peak(left: float, centre: float, right: float) -> float:
    """Offset of the vertex of the parabola through three equally spaced samples, in (-0.5, 0.5)."""
    denominator = left - 2.0 * centre + right
    if denominator >= 0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / denominator, -0.5, 0.5))
