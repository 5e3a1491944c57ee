"""The adaptive sweep's planner: which frequencies to measure next, from the speeds measured so far.

A pure function of its inputs (settings, range, the curve so far, the frequencies already placed, and a seed for
ties), so that a resumed session takes the same decisions as an uninterrupted one. How points are chosen
(docs/sweeps.md): a coarse pass over the range, then rounds of at most `batch` frequencies, each placed by the
rules in turn (`PEAK_WEIGHT` placements per peak rule while its top is coarse, one per other rule, then round
again), so exploring is
never starved by the peaks:
- "forward-peak" / "backward-peak": the fitted peak (`labrig.analysis.peaks`) and the midpoints of the two
  intervals beside the extreme point, while they are wider than `min_step_hz`;
- "model": once, after the coarse pass, where a kappa-only fit of the model to the coarse points puts its
  forward and backward peaks (the resonances the coarse grid may straddle);
- "reversal": the midpoint of an interval across which the speed changes sign, both ends significant;
- "roughness": the midpoint beside the point that disagrees most with the straight line through its neighbours
  (in standard errors), where that exceeds `rough_sigma`: a feature the grid does not resolve yet;
- "range-end": an extreme at the last coarse point below the range's end: the end itself.
Every frequency lies on the lattice start + k * min_step / 2, and no two are closer than min_step / 2, so the
frequencies a plan can ever reach are known (and checked against the limits) before anything is switched on.
The planner stops when the budget of frequencies per repeat is spent or no rule wants a point.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:  # the plan model imports this module: pandas and the peak fits load only when a round is planned
    from labrig.analysis.compare.aggregate import SpeedCurve
    from labrig.analysis.compare.regions import RegionOptions
    from labrig.analysis.peaks import PeakDirection, PeakEstimate

Rule = Literal["coarse", "forward-peak", "backward-peak", "model", "reversal", "roughness", "range-end"]
RULES: tuple[str, ...] = ("coarse", "forward-peak", "backward-peak", "model", "reversal", "roughness", "range-end")
#: Placements a peak rule makes per turn while its top is still coarse (points further apart than
#: `UNRESOLVED_STEPS` minimum steps), against one for each other rule: an unresolved peak is worth the most.
PEAK_WEIGHT = 1
UNRESOLVED_STEPS = 4
#: (frequencies in Hz) -> model speeds in mm/s, e.g. a fitted model; None when no fit is possible.
ModelGuess = Callable[["SpeedCurve"], Callable[[np.ndarray], np.ndarray] | None]


class AdaptiveSettings(BaseModel):
    """How an adaptive sweep spends its steps."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    budget: int = Field(default=45, ge=3, le=100_000, description="most frequencies per repeat, coarse pass "
                        "included")
    min_step_hz: float = Field(default=100.0, gt=0, description="intervals this narrow are not split further")
    batch: int = Field(default=4, ge=1, le=1000, description="frequencies added per round (each measured in "
                       "every repeat before the next decision)")
    model_guided: bool = Field(default=True, description="place points where a kappa-only model fit to the "
                               "coarse pass puts its peaks")
    rough_sigma: float = Field(default=4.0, gt=0, description="a point off the line through its neighbours by "
                               "this many standard errors marks a feature to resolve")

    @property
    def quantum_hz(self) -> float:
        return self.min_step_hz / 2


@dataclass(frozen=True)
class Placement:
    """One frequency the planner chose and the rule that chose it."""

    freq_hz: float
    rule: str


def lattice(start_hz: float, stop_hz: float, settings: AdaptiveSettings) -> np.ndarray:
    """Every frequency an adaptive plan may ever place: start + k * quantum up to stop, and stop itself."""
    quantum = settings.quantum_hz
    n = int(math.floor((stop_hz - start_hz) / quantum + 1e-9))
    points = start_hz + quantum * np.arange(n + 1)
    if stop_hz - points[-1] > 1e-6:
        points = np.append(points, stop_hz)
    return np.round(points, 3)


def coarse_pass(start_hz: float, stop_hz: float, step_hz: float) -> list[Placement]:
    """The first round: start, start + step, ... up to stop (the paper's grid at the coarse step)."""
    n = int(math.floor((stop_hz - start_hz) / step_hz + 1e-9))
    return [Placement(round(start_hz + step_hz * k, 3), "coarse") for k in range(n + 1)]


def next_round(settings: AdaptiveSettings, start_hz: float, stop_hz: float, placed: Sequence[float],
               curve: SpeedCurve | None, round_number: int, seed: int = 0,
               model: ModelGuess | None = None) -> list[Placement]:
    """The frequencies of round `round_number` (>= 1), given every frequency placed so far and the curve measured
    at them (repeats aggregated); empty when the sweep is done."""
    room = min(settings.batch, settings.budget - len(set(round(f, 3) for f in placed)))
    if room <= 0 or curve is None or not curve.valid.any():
        return []
    chooser = _Chooser(settings, start_hz, stop_hz, placed, room)
    freqs, values, errors = _points(curve)
    from labrig.analysis.peaks import find_peaks

    peaks = find_peaks(curve)
    queues: list[tuple[str, list[float]]] = []
    weights: dict[str, int] = {}
    directions: tuple[PeakDirection, ...] = ("forward", "backward")
    for direction in directions:
        peak = peaks.get(direction)
        if peak is not None:
            sign = 1 if direction == "forward" else -1
            queues.append((f"{direction}-peak", _peak_candidates(peak, freqs, values, settings, sign)))
            coarse_top = peak.method == "grid" or peak.spacing_hz > UNRESOLVED_STEPS * settings.min_step_hz
            weights[f"{direction}-peak"] = PEAK_WEIGHT if coarse_top else 1
    if round_number == 1 and settings.model_guided and model is not None:
        predictor = model(curve)
        if predictor is not None:
            queues.append(("model", _model_candidates(predictor, start_hz, stop_hz, settings)))
    queues.append(("roughness", _roughness_candidates(freqs, values, errors, settings, seed)))
    queues.append(("reversal", _reversal_candidates(freqs, values, errors, curve, settings)))
    queues.append(("range-end", _range_end_candidates(freqs, values, start_hz, stop_hz)))
    # one placement per rule in turn, so that exploring (roughness, reversals) is never starved by the peaks
    while len(chooser.chosen) < room and any(candidates for _, candidates in queues):
        for rule, candidates in queues:
            for _ in range(weights.get(rule, 1)):
                while candidates and not chooser.offer(candidates.pop(0), rule):
                    pass
    return chooser.chosen


class _Chooser:
    """Collects placements on the lattice, away from every placed point, up to the round's room."""

    def __init__(self, settings: AdaptiveSettings, start_hz: float, stop_hz: float, placed: Sequence[float],
                 room: int) -> None:
        self.settings, self.start, self.stop, self.room = settings, start_hz, stop_hz, room
        self.taken = sorted(round(float(f), 3) for f in placed)
        self.chosen: list[Placement] = []

    def offer(self, freq_hz: float, rule: str) -> bool:
        """Place `freq_hz` (snapped to the lattice) unless the round is full or a point is already that near."""
        if len(self.chosen) >= self.room or not math.isfinite(freq_hz):
            return False
        f = self._snap(freq_hz)
        if any(abs(f - t) < self.settings.quantum_hz - 1e-6 for t in self.taken):
            return False
        self.taken.append(f)
        self.chosen.append(Placement(f, rule))
        return True

    def _snap(self, freq_hz: float) -> float:
        quantum = self.settings.quantum_hz
        f = min(max(freq_hz, self.start), self.stop)
        if f >= self.stop - 1e-6:
            return round(self.stop, 3)
        k = round((f - self.start) / quantum)
        return round(min(self.start + k * quantum, self.stop), 3)


def _points(curve: SpeedCurve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    keep = curve.valid & np.isfinite(curve.mean_mm_s)
    errors = np.nan_to_num(curve.sem_mm_s[keep], nan=0.0)
    return curve.freq_hz[keep], curve.mean_mm_s[keep], errors


def _peak_candidates(peak: PeakEstimate, freqs: np.ndarray, values: np.ndarray, settings: AdaptiveSettings,
                     sign: int) -> list[float]:
    """Where to measure next around a peak: the fitted top (unless a point is within the minimum step of it),
    then the middles of the intervals across the fitted
    points and beside them (the widest first, the extreme point's own first among equals), while they are wider
    than the minimum step: the top is filled evenly, so a rough plateau is fitted as a whole."""
    top = int(np.argmax(sign * values))
    lo = max(int(np.searchsorted(freqs, peak.lo_hz - 1e-6)) - 1, 0)
    hi = min(int(np.searchsorted(freqs, peak.hi_hz + 1e-6)), freqs.size - 1)
    intervals = []
    for i in range(lo, hi):
        width = float(freqs[i + 1] - freqs[i])
        if width > settings.min_step_hz + 1e-6:
            beside_top = i in (top - 1, top)
            intervals.append((-round(width, 3), not beside_top, float((freqs[i] + freqs[i + 1]) / 2)))
    intervals.sort()
    nearest = float(np.min(np.abs(freqs - peak.freq_hz))) if freqs.size else math.inf
    out = [peak.freq_hz] if peak.method != "grid" and nearest > settings.min_step_hz + 1e-6 else []
    return out + [f for *_, f in intervals]


def _model_candidates(predictor: Callable[[np.ndarray], np.ndarray], start_hz: float, stop_hz: float,
                      settings: AdaptiveSettings) -> list[float]:
    """The fitted model's forward and backward peaks, looked for on a grid of 2.5 minimum steps (at most 400
    points over the range; the data rules refine from there)."""
    step = max(settings.min_step_hz * 2.5, (stop_hz - start_hz) / 400)
    grid = np.arange(start_hz, stop_hz + 1e-6, step)
    speeds = np.asarray(predictor(grid), dtype=float)
    finite = np.isfinite(speeds)
    if not finite.any():
        return []
    out = []
    if np.nanmax(speeds) > 0:
        out.append(float(grid[int(np.nanargmax(np.where(finite, speeds, -np.inf)))]))
    if np.nanmin(speeds) < 0:
        out.append(float(grid[int(np.nanargmin(np.where(finite, speeds, np.inf)))]))
    return out


def _significant(values: np.ndarray, errors: np.ndarray, options: RegionOptions) -> np.ndarray:
    return np.abs(values) > np.fmax(options.sigma * errors, options.abs_floor_mm_s)


def _reversal_candidates(freqs: np.ndarray, values: np.ndarray, errors: np.ndarray, curve: SpeedCurve,
                         settings: AdaptiveSettings) -> list[float]:
    """Middles of intervals where the speed goes from significantly one way to significantly the other, the
    ones nearest the regions' edges (the reversals the report measures) first."""
    from labrig.analysis.compare.regions import RegionOptions, detect_regions

    options = RegionOptions(bootstrap=0)
    moving = _significant(values, errors, options)
    candidates = []
    for i in range(freqs.size - 1):
        width = freqs[i + 1] - freqs[i]
        if width <= settings.min_step_hz + 1e-6:
            continue
        if moving[i] and moving[i + 1] and np.sign(values[i]) != np.sign(values[i + 1]):
            candidates.append((-min(abs(values[i]), abs(values[i + 1])), float((freqs[i] + freqs[i + 1]) / 2)))
    regions = detect_regions(curve, options)
    for region in (regions.forward, regions.backward):  # a region's edge beside a point moving the other way
        if region is None:
            continue
        for edge, outward in ((region.lo_hz, -1), (region.hi_hz, 1)):
            j = int(np.argmin(np.abs(freqs - edge)))
            k = j + outward
            if 0 <= k < freqs.size and abs(freqs[k] - freqs[j]) > settings.min_step_hz + 1e-6:
                candidates.append((-abs(values[j]), float((freqs[j] + freqs[k]) / 2)))
    candidates.sort()
    seen: list[float] = []
    for _, f in candidates:
        if all(abs(f - s) > 1e-6 for s in seen):
            seen.append(f)
    return seen


def _roughness_candidates(freqs: np.ndarray, values: np.ndarray, errors: np.ndarray, settings: AdaptiveSettings,
                          seed: int) -> list[float]:
    """Beside the points that sit furthest (in standard errors) off the line through their neighbours, the wider
    interval first; ties broken by the seed."""
    if freqs.size < 3:
        return []
    scored = []
    floor = max(float(np.median(errors[errors > 0])) if np.any(errors > 0) else 0.0, 1e-6)
    for i in range(1, freqs.size - 1):
        f0, f1, f2 = freqs[i - 1], freqs[i], freqs[i + 1]
        line = values[i - 1] + (values[i + 1] - values[i - 1]) * (f1 - f0) / (f2 - f0)
        off = abs(values[i] - line) / max(errors[i], floor)
        if off < settings.rough_sigma:
            continue
        for a, b in sorted(((f0, f1), (f1, f2)), key=lambda ab: ab[0] - ab[1]):
            if b - a > settings.min_step_hz + 1e-6:
                scored.append((off * (b - a), float((a + b) / 2)))
    rng = np.random.default_rng(seed)
    jitter = rng.random(len(scored))
    order = sorted(range(len(scored)), key=lambda n: (-scored[n][0], jitter[n]))
    return [scored[n][1] for n in order]


def _range_end_candidates(freqs: np.ndarray, values: np.ndarray, start_hz: float, stop_hz: float) -> list[float]:
    """An extreme sitting at the last (first) measured point short of the range's end: measure the end."""
    out = []
    if freqs.size and freqs[-1] < stop_hz - 1e-6:
        if int(np.argmax(values)) == freqs.size - 1 or int(np.argmin(values)) == freqs.size - 1:
            out.append(stop_hz)
    if freqs.size and freqs[0] > start_hz + 1e-6:
        if int(np.argmax(values)) == 0 or int(np.argmin(values)) == 0:
            out.append(start_hz)
    return out


__all__ = ["RULES", "AdaptiveSettings", "ModelGuess", "Placement", "Rule", "coarse_pass", "lattice", "next_round"]
