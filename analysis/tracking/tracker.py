"""Follow the painted dot frame by frame: acquire, predict, localise in a small window, re-acquire when lost.

One `DotTracker` per video; feed it frames in order with `update(frame)` (or `feed(frame)`, then `fixes()`).
After the first fix the work per frame is one small-window measurement, a single compiled call
(`follow.follow`) in the steady case; the full-frame search runs only to acquire the dot and when it is lost.
A frame whose fix is doubtful is reported lost with a status, never guessed.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.tracking import blob, follow
from labrig.analysis.tracking.detect import Candidate, find_candidates
from labrig.analysis.tracking.options import TrackOptions

# Per-frame status values (the names of follow's status codes).
OK, REACQUIRED, NOT_FOUND, LOW_QUALITY, AT_EDGE, COVERED, MISMATCH, JUMP = follow.STATUS_NAMES
# COVERED: another bright object covers too much of the dot's edge to measure it unbiased; MISMATCH: a blob
# was there, but its size or contrast does not match the dot's; JUMP: a dot-like blob too far from where
# the motion so far puts the dot.
FOUND_STATUSES = (OK, REACQUIRED)
REJECTED_STATUSES = (NOT_FOUND, LOW_QUALITY, AT_EDGE, COVERED, MISMATCH, JUMP)
MASKED_FLAG = "masked"  # found, with pixels of another bright object masked out of the measurement

_AMBIGUOUS_RATIO = 0.5  # a second candidate this plausible (mass ratio) makes the first frame ambiguous
_CODE = {name: code for code, name in enumerate(follow.STATUS_NAMES)}
_NAMES = np.array(follow.STATUS_NAMES, dtype=object)
_SATURATION = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


class Fix(NamedTuple):
    """The tracker's answer for one frame; x, y are NaN unless `found`; `masked` is the share of the edge masked."""

    found: bool
    x: float
    y: float
    quality: float
    status: str
    masked: float = 0.0


class FixLog(NamedTuple):
    """Every frame's fix so far, as columns (`DotTracker.fixes()`)."""

    found: np.ndarray
    x: np.ndarray
    y: np.ndarray
    quality: np.ndarray
    masked: np.ndarray
    status: list[str]


class AmbiguousDot(AnalysisError):
    """Two or more plausible dots where the dot is acquired: the tracker will not guess which one."""


class _Reference(NamedTuple):
    """What the dot looked like when last seen well (a read-only view of the tracker's state)."""

    area: float
    contrast: float
    threshold: float
    radius: float
    plateau: float
    noise: float
    plateau_noise: float  # scatter on the dot itself: shot noise makes it larger than the surround's


_LOST = Fix(False, math.nan, math.nan, 0.0, NOT_FOUND)


class DotTracker:
    """Stateful tracker of one dot; `update(frame)` returns a `Fix` for each frame in order (`feed(frame)` only
    records it, for `fixes()` at the end: the steady case then makes no Python object per frame)."""

    def __init__(self, options: TrackOptions | None = None) -> None:
        self.options = options or TrackOptions()
        self.sign = 1.0 if self.options.polarity == "bright" else -1.0
        self._state = follow.new_state(self.sign, self.options.low_fraction, self.options.search_px,
                                       self.options.min_quality)
        self._log = np.empty((1024, follow.LOG_SIZE))
        self._steady = False  # whether `follow.follow` may try the next frame
        self._dtype: np.dtype | None = None
        self._saturation = math.inf
        self.reacquisitions = 0
        self.frames_seen = -1  # index of the frame being processed
        self._template: np.ndarray | None = None
        self._anchor = (0.0, 0.0)
        self._shape: tuple[int, int] | None = None
        self.notes: list[str] = []  # what the caller should hear about how the dot was chosen

    @property
    def reference(self) -> _Reference | None:
        """The dot's learnt appearance, once acquired."""
        if self._state[follow.HAS_REF] == 0:
            return None
        return _Reference(*self._state[follow.REFERENCE].tolist())

    @property
    def dot_radius_px(self) -> float | None:
        """Radius of the dot as measured (from its area at the half-way threshold), once acquired."""
        return float(self._state[follow.RADIUS]) if self._state[follow.HAS_REF] else None

    @property
    def _last(self) -> tuple[float, float] | None:
        if self._state[follow.HAS_LAST] == 0:
            return None
        return float(self._state[follow.LAST_X]), float(self._state[follow.LAST_Y])

    @property
    def _since_fix(self) -> int:
        return int(self._state[follow.SINCE_FIX])

    def update(self, frame: np.ndarray) -> Fix:
        """Locate the dot in the next frame."""
        self.feed(frame)
        return self.fix_at(self.frames_seen)

    def feed(self, frame: np.ndarray) -> bool:
        """Locate the dot in the next frame and record the fix; returns whether the dot was found."""
        if frame.ndim != 2:
            raise ValueError("DotTracker needs 2-D grey frames")
        row = self.frames_seen + 1
        if row == len(self._log):
            self._log = np.concatenate([self._log, np.empty_like(self._log)])
        if frame.dtype is not self._dtype:
            self._dtype, self._saturation = frame.dtype, _SATURATION.get(frame.dtype, math.inf)
        if self._steady:
            status = follow.follow(frame, self._state, self._saturation, self._log, row)
            if status != follow.FALLBACK:
                self.frames_seen = row
                return status == follow.OK
        self._shape = frame.shape
        self.frames_seen = row
        fix = self._locate(frame)
        follow.advance(self._state, fix.found, fix.x, fix.y)
        follow.record(self._log, row, fix.found, fix.x, fix.y, fix.quality, fix.masked, _CODE[fix.status])
        self._steady = self.options.method == "centroid" and self.reference is not None
        return fix.found

    def fix_at(self, frame: int) -> Fix:
        """The fix recorded for a frame already fed."""
        x, y, quality, masked, code = self._log[frame].tolist()
        return Fix(code in (follow.OK, follow.REACQUIRED), x, y, quality, follow.STATUS_NAMES[int(code)], masked)

    def fixes(self) -> FixLog:
        """Every frame's fix so far, as columns."""
        log = self._log[:self.frames_seen + 1]
        codes = log[:, follow.LOG_STATUS].astype(np.int64)
        return FixLog((codes == follow.OK) | (codes == follow.REACQUIRED), log[:, follow.LOG_X].copy(),
                      log[:, follow.LOG_Y].copy(), log[:, follow.LOG_QUALITY].copy(), log[:, follow.LOG_MASKED].copy(),
                      _NAMES[codes].tolist())

    def _locate(self, frame: np.ndarray) -> Fix:
        """The Python path of `feed`: acquisition, following with retries, and re-acquisition."""
        if self.reference is None:
            return self._acquire(frame)
        fix = self._follow(frame) if self.options.method == "centroid" else self._follow_template(frame)
        if not fix.found and fix.status not in (AT_EDGE, COVERED):  # a covered dot is there: no search
            again = self._reacquire(frame)
            if again.found:
                fix = again
                self.reacquisitions += 1
        return fix

    # -- state -------------------------------------------------------------------------------------------

    def _predicted(self) -> tuple[float, float]:
        return follow.predicted(self._state)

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
                 ref_area: float, retry: bool = True) -> tuple[np.ndarray, tuple[int, int, int, int], str]:
        """Measure the blob near (cx, cy); returns (result vector in frame coords, window, status)."""
        ref = self.reference
        distance_scale = max(4.0, ref.radius) if ref else 8.0
        margin = follow.plateau_margin(self._state, self._saturation)
        for _ in range(2 if retry else 1):
            window = self._window(cx, cy, half)
            x0, y0, x1, y1 = window
            if x1 - x0 < 3 or y1 - y0 < 3:
                return np.zeros(blob.RESULT_SIZE), window, NOT_FOUND
            roi = frame[y0:y1, x0:x1]
            result = blob.measure_blob(roi, self.sign, threshold, self.options.low_fraction, cx - x0, cy - y0,
                                       ref_area, distance_scale, follow.MIN_AREA, margin)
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
            cx, cy = float(result[blob.X]), float(result[blob.Y])  # a poor prediction cut the blob: centre, retry
        return result, window, NOT_FOUND

    def _quality(self, result: np.ndarray) -> float:
        """Quality in [0, 1] (see `follow.quality`)."""
        return follow.quality(result, self._state)

    def _accept(self, result: np.ndarray, status: str, check_motion: bool = True) -> Fix:
        """A fix only for a blob that is the dot: its size, contrast, an uncovered edge and the motion so far."""
        quality = self._quality(result)
        masked = float(result[blob.MASKED])
        if status == OK:
            status = follow.STATUS_NAMES[follow.verdict(result, self._state, check_motion)]
        if status != OK:
            return Fix(False, math.nan, math.nan, quality, status, masked)
        if masked == 0:
            follow.learn(self._state, result, False)
        return Fix(True, float(result[blob.X]), float(result[blob.Y]), quality, OK, masked)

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

    def _commit(self, frame: np.ndarray, refined: np.ndarray) -> None:
        """Take the probed blob as the dot: learn its appearance (and cut the template)."""
        follow.learn(self._state, refined, True)
        if self.options.method == "template":
            self._cut_template(frame, float(refined[blob.X]), float(refined[blob.Y]))

    def _probe_at(self, frame: np.ndarray, cx: float, cy: float, half: int, area: float = 0.0
                  ) -> tuple[Fix, np.ndarray]:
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
        masked = float(refined[blob.MASKED])
        if masked > follow.MAX_MASKED or refined[blob.RADIAL] == 0:
            return Fix(False, math.nan, math.nan, self._quality(refined), COVERED, masked), refined
        quality = self._quality(refined)
        if quality < self.options.min_quality:
            return Fix(False, math.nan, math.nan, quality, LOW_QUALITY), refined
        return Fix(True, float(refined[blob.X]), float(refined[blob.Y]), quality, OK, masked), refined

    def _acquire(self, frame: np.ndarray) -> Fix:
        opts = self.options
        _check_inside(frame, opts.roi, opts.seed)
        if opts.seed is not None and self._last is None:
            radius = opts.dot_radius_px or 8.0
            return self._try_acquire_at(frame, opts.seed[0], opts.seed[1], max(24, int(3 * radius + 8)))
        radius_cap = opts.dot_radius_px * 1.6 if opts.dot_radius_px else opts.max_dot_radius_px
        candidates = find_candidates(frame, self.sign, radius_cap, opts.dot_radius_px, opts.roi,
                                     min_radius_px=opts.min_dot_radius_px)
        best = _LOST
        plausible: list[tuple[Candidate, Fix, np.ndarray]] = []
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

    def _resolve_ambiguity(self, plausible: list[tuple[Candidate, Fix, np.ndarray]]
                           ) -> tuple[Candidate, Fix, np.ndarray]:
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
        """Measure the dot where the motion so far puts it (`follow.follow` is the compiled steady case of this)."""
        ref = self.reference
        assert ref is not None and self._last is not None
        px, py = self._predicted()
        result, _, status = self._measure(frame, px, py, follow.half_window(self._state), ref.threshold, ref.area)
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


def _check_inside(frame: np.ndarray, roi: tuple[int, int, int, int] | None,
                  seed: tuple[float, float] | None) -> None:
    """A region of interest or seed point off the frame is the user's slip, not a lost dot: say so."""
    height, width = frame.shape[:2]
    if roi is not None:
        x, y, w, h = roi
        if w <= 0 or h <= 0 or x >= width or y >= height or x + w <= 0 or y + h <= 0:
            raise AnalysisError(f"the ROI {x},{y},{w},{h} (x, y, width, height) lies outside the {width}×{height} "
                                f"frame; give one inside it, e.g. --roi 0,0,{width},{height}")
    if seed is not None and not (0 <= seed[0] < width and 0 <= seed[1] < height):
        raise AnalysisError(f"the seed point {seed[0]:g},{seed[1]:g} lies outside the {width}×{height} frame; "
                            "give the dot's pixel position in the first frame")
