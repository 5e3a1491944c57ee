"""When the output really carries the programmed sine: drive regimes over time, bursts, and the event log.

The emulator tells the recorder its regime after every message (continuous, off, periodic bursts,
triggered bursts, gated bursts, or "other" for sweeps and modulation) and every trigger or gate edge;
`carrying(t0, t1)` integrates over that history.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class TimelineEvent:
    """One thing that happened at the output, on the emulator's clock."""

    t: float
    kind: str    # output_on, output_off, trigger, burst_start, burst_end, reset
    detail: str


@dataclass(frozen=True)
class Regime:
    """How the output behaves from some instant on; `on_s` is one burst's length (math.inf: endless)."""

    kind: str  # off, continuous, other, periodic, triggered, gated
    period_s: float = 0.0
    on_s: float = 0.0
    delay_s: float = 0.0
    cycle_s: float = 0.0
    invert: bool = False


OFF = Regime("off")
CONTINUOUS = Regime("continuous")
OTHER = Regime("other")


@dataclass
class _Segment:
    start: float
    regime: Regime
    bursts: list[list[float]] = field(default_factory=list)  # [start, end] pairs, in order


def _periodic_on(a: float, b: float, period: float, on: float) -> float:
    """Time within [a, b] (measured from the burst train's origin) spent inside a burst."""
    def cumulative(x: float) -> float:
        whole, part = divmod(x, period)
        return whole * on + min(part, on)
    return cumulative(b) - cumulative(a)


class DriveRecorder:
    """History of drive regimes and bursts; not thread-safe (the emulator holds its lock)."""

    def __init__(self, start: float) -> None:
        self._segments = [_Segment(start, OFF)]
        self._events: list[TimelineEvent] = []
        self._pending_ends: list[tuple[float, str]] = []
        self._gate_high = False

    # ----- inputs ----------------------------------------------------------------------------

    def event(self, t: float, kind: str, detail: str = "") -> None:
        self._flush(t)
        self._events.append(TimelineEvent(t, kind, detail))

    def set_regime(self, t: float, regime: Regime) -> None:
        """The output behaves as `regime` from `t` on (no-op if it already does)."""
        current = self._segments[-1]
        if current.regime == regime:
            return
        self._close(current, t)
        self._segments.append(_Segment(t, regime))
        if regime.kind == "periodic":
            self.event(t, "trigger", f"IMM: a {regime.on_s:g} s burst every {regime.period_s:g} s")
        if regime.kind == "gated" and self._gate_high != regime.invert:
            self._open_burst(self._segments[-1], t, "gate active")

    def trigger(self, t: float, source: str) -> bool:
        """A BUS or EXT trigger at `t`; returns False if it was ignored (not armed, or a burst is running)."""
        self.event(t, "trigger", source)
        segment = self._segments[-1]
        if segment.regime.kind != "triggered":
            return False
        begin = t + segment.regime.delay_s
        if segment.bursts and segment.bursts[-1][1] > begin:
            return False  # the unit ignores triggers while a burst is under way
        segment.bursts.append([begin, begin + segment.regime.on_s])
        self._events.append(TimelineEvent(begin, "burst_start", f"{source}-triggered"))
        self._pending_ends.append((begin + segment.regime.on_s, f"{source}-triggered"))
        return True

    def gate(self, t: float, high: bool) -> None:
        """The rear-panel Trig In level changed (gated bursts follow it)."""
        self._gate_high = high
        segment = self._segments[-1]
        if segment.regime.kind != "gated":
            return
        active = high != segment.regime.invert
        running = bool(segment.bursts) and math.isinf(segment.bursts[-1][1])
        if active and not running:
            self._open_burst(segment, t, "gate active")
        elif not active and running:
            begin = segment.bursts[-1][0]
            cycle = segment.regime.cycle_s
            end = begin + math.ceil((t - begin) / cycle - 1e-9) * cycle if cycle > 0 else t
            segment.bursts[-1][1] = end  # the cycle under way is completed
            self._pending_ends = [(end, "gate inactive")]

    # ----- outputs ---------------------------------------------------------------------------

    def busy_until(self, t: float) -> float:
        """When the burst under way at `t` ends (t if none, or if it never ends)."""
        bursts = self._segments[-1].bursts
        if bursts and bursts[-1][0] <= t < bursts[-1][1] and math.isfinite(bursts[-1][1]):
            return bursts[-1][1]
        return t

    def events(self, now: float) -> list[TimelineEvent]:
        self._flush(now)
        return sorted(self._events, key=lambda event: event.t)

    def carrying(self, t0: float, t1: float) -> float:
        """Fraction of [t0, t1] during which the programmed sine is on the output (the state at t0 if t1 <= t0)."""
        if t1 <= t0:
            return 1.0 if self._carried(t0, t0 + 1e-12) > 0 else 0.0
        return min(1.0, max(0.0, self._carried(t0, t1) / (t1 - t0)))

    # ----- internals -------------------------------------------------------------------------

    def _open_burst(self, segment: _Segment, t: float, detail: str) -> None:
        segment.bursts.append([t, math.inf])
        self._events.append(TimelineEvent(t, "burst_start", detail))

    def _close(self, segment: _Segment, t: float) -> None:
        """End `segment` at `t`: bursts are cut short there, their end events move to `t`."""
        bursts = segment.bursts
        open_gate = segment.regime.kind == "gated" and bool(bursts) and math.isinf(bursts[-1][1])
        segment.bursts = [[begin, min(end, t)] for begin, end in bursts if begin < t]
        self._pending_ends = [(min(end, t), detail) for end, detail in self._pending_ends]
        if open_gate:
            self._pending_ends.append((t, "output stopped"))
        self._flush(t)

    def _flush(self, now: float) -> None:
        due = [item for item in self._pending_ends if item[0] <= now]
        self._pending_ends = [item for item in self._pending_ends if item[0] > now]
        self._events.extend(TimelineEvent(end, "burst_end", detail) for end, detail in due)

    def _carried(self, t0: float, t1: float) -> float:
        total = 0.0
        for index, segment in enumerate(self._segments):
            end = self._segments[index + 1].start if index + 1 < len(self._segments) else math.inf
            a, b = max(t0, segment.start), min(t1, end)
            if b <= a:
                continue
            regime = segment.regime
            if regime.kind == "continuous":
                total += b - a
            elif regime.kind == "periodic":
                total += _periodic_on(a - segment.start, b - segment.start, regime.period_s, regime.on_s)
            elif regime.kind in ("triggered", "gated"):
                total += sum(max(0.0, min(b, hi) - max(a, lo)) for lo, hi in segment.bursts)
        return total
