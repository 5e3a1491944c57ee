"""Speed-versus-frequency sweeps with the paper's protocol: drive +A cos(omega t), speed over the last window.

The fast engine runs compiled, in chunks, in this process (it releases the GIL) or on spawned worker processes
for large sweeps; the reference engine runs the event-driven scipy integrator per frequency, optionally on
worker processes too. Both return the same `SweepResult`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Sequence
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model._jit import jit
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.equilibrium import equilibrium_deflection
from labrig.analysis.model.fast import STATUS_BREAKDOWN, STATUS_CHATTER, STATUS_OK, base_constants, run_constants, run_speed
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.regimes import NORMAL_MODES
from labrig.analysis.model.resonances import resonances

if TYPE_CHECKING:
    import pandas as pd

#: Fast-engine steps per period of the fastest motion (drive or slip resonance). 16 gives a median relative
#: error ~2e-5 against the reference on the paper's 1-kHz grid; 24 gives ~4e-6 at 1.5x the cost.
DEFAULT_STEPS_PER_CYCLE = 16
#: Frequencies per compiled call: small enough for a lively progress bar, large enough to amortise dispatch.
CHUNK_SIZE = 1024
#: From this many frequencies on, the fast engine uses worker processes by default (start-up ~2 s).
POOL_THRESHOLD = 2000
_MAX_EVENTS_PER_CYCLE = 200

ENGINES = ("fast", "reference")
STATUS_TEXT = {STATUS_OK: "ok", STATUS_BREAKDOWN: "breakdown", STATUS_CHATTER: "chatter"}

Progress = Callable[[int], None]


@dataclass(frozen=True)
class SweepResult:
    """Per-frequency speeds (m/s) and diagnostics; speed is NaN where the model broke down (see `status`)."""

    freq_hz: np.ndarray
    speed: np.ndarray
    normal_force_min: np.ndarray  # N
    max_lift: np.ndarray  # max(y - R sin theta0), m
    negative_normal_fraction: np.ndarray
    first_slip_time: np.ndarray  # s, NaN when the tip never slipped
    status: np.ndarray  # 0 ok, 1 breakdown (theta left (0, pi/2)), 2 chattering

    def to_frame(self) -> pd.DataFrame:
        """Table with unit-carrying column names, as `labrig predict` writes it."""
        import pandas as pd
        return pd.DataFrame({
            "freq_hz": self.freq_hz,
            "speed_mm_s": self.speed * 1e3,
            "normal_force_min_n": self.normal_force_min,
            "max_lift_m": self.max_lift,
            "negative_normal_fraction": self.negative_normal_fraction,
            "first_slip_time_s": self.first_slip_time,
            "status": [STATUS_TEXT.get(int(s), str(s)) for s in self.status],
        })


# --- validation ----------------------------------------------------------------------------------------------
def _frequencies(freqs_hz: Sequence[float] | np.ndarray) -> np.ndarray:
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    if freqs.ndim != 1 or not np.all(np.isfinite(freqs)) or np.any(freqs <= 0.0):
        raise AnalysisError("sweep frequencies must be positive finite numbers in Hz — check the frequency list")
    return freqs


def _check_protocol(amplitude: float, duration: float, window: float, normal: str, engine: str) -> None:
    if not (math.isfinite(amplitude) and amplitude >= 0.0):
        raise AnalysisError(f"drive amplitude {amplitude!r} m is not a non-negative number — give A >= 0 in metres")
    if not (math.isfinite(duration) and duration > 0.0):
        raise AnalysisError(f"run duration {duration!r} s is not positive — give a duration above 0")
    if not (0.0 < window <= duration):
        raise AnalysisError(f"speed window {window!r} s must lie in (0, duration = {duration:g} s]"
                            " — shorten the window or lengthen the run")
    if normal not in NORMAL_MODES:
        raise AnalysisError(f"unknown normal-force mode {normal!r} — use 'signed' or 'abs'")
    if engine not in ENGINES:
        raise AnalysisError(f"unknown engine {engine!r} — use 'fast' or 'reference'")


# --- fast engine ---------------------------------------------------------------------------------------------
def _base_constants(p: RobotParams, normal: str) -> np.ndarray:
    return base_constants(p.mass, p.leg_length, p.theta0, p.kappa, p.mu_s, p.mu_k, p.g, p.damping,
                          equilibrium_deflection(p), normal == "abs")


def steps_per_cycle(p: RobotParams, omegas: np.ndarray, per_cycle: int = DEFAULT_STEPS_PER_CYCLE) -> np.ndarray:
    """Whole steps per drive period so that both the drive and the fastest slip resonance get `per_cycle`."""
    res = resonances(p)
    fastest = max(w for w in (res.omega_theta, res.omega_y, res.omega_yn_exact, res.omega_yp_exact)
                  if math.isfinite(w))
    return np.maximum(per_cycle, np.ceil(per_cycle * fastest / omegas)).astype(np.int64)


@jit(nogil=True)
def _chunk_kernel(base, amplitude, sign, omegas, steps, duration, t_window, max_events, out):
    for i in range(omegas.size):
        omega = omegas[i]
        C = run_constants(base, amplitude, omega, sign, 0.0)
        max_ev = int(max_events * duration * omega / (2.0 * math.pi)) + 1000
        speed, n_min, lift, negative, status, first_slip, _switches = run_speed(
            C, duration, t_window, steps[i], max_ev)
        out[i, 0] = speed
        out[i, 1] = n_min
        out[i, 2] = lift
        out[i, 3] = negative
        out[i, 4] = status
        out[i, 5] = first_slip


def sweep_chunk(p: RobotParams, freqs_hz: np.ndarray, amplitude: float, duration: float, window: float,
                normal: str, per_cycle: int = DEFAULT_STEPS_PER_CYCLE, sign: int = 1) -> np.ndarray:
    """Fast engine on one chunk, in this thread; rows (speed, N_min, max lift, fraction N<0, status, first slip).

    Top-level and picklable, so chunks can be farmed out to worker processes. The compiled loop releases
    the GIL, so threads may also run chunks side by side.
    """
    omegas = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
    out = np.empty((omegas.size, 6))
    steps = steps_per_cycle(p, omegas, per_cycle)
    _chunk_kernel(_base_constants(p, normal), float(amplitude), float(sign), omegas, steps, float(duration),
                  float(duration - window), float(_MAX_EVENTS_PER_CYCLE), out)
    out[:, 1] *= p.mass
    return out


def _balanced_chunks(n: int, size: int) -> Iterator[np.ndarray]:
    """Index chunks of about `size`, each spanning the whole range so chunks cost about the same."""
    count = max(1, math.ceil(n / size))
    for k in range(count):
        yield np.arange(k, n, count)


def _pool(processes: int) -> ProcessPoolExecutor:
    # "spawn": a forked child of a process whose OpenMP/BLAS/OpenCV threads already ran can deadlock.
    return ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"))


def _resolve_processes(processes: int | None, count: int) -> int:
    if processes is None:
        return default_processes() if count >= POOL_THRESHOLD else 1
    if processes < 1:
        raise AnalysisError(f"processes={processes!r} must be at least 1 — use 1 to stay in this process")
    return processes


def _fast_sweep(p: RobotParams, freqs: np.ndarray, amplitude: float, duration: float, window: float,
                normal: str, per_cycle: int, sign: int, progress: Progress | None,
                processes: int) -> np.ndarray:
    rows = np.empty((freqs.size, 6))
    chunks = list(_balanced_chunks(freqs.size, CHUNK_SIZE))
    done = 0
    if processes > 1 and freqs.size > 1:
        if len(chunks) < processes:
            chunks = list(_balanced_chunks(freqs.size, math.ceil(freqs.size / processes)))
        with _pool(min(processes, len(chunks))) as pool:
            futures = {pool.submit(sweep_chunk, p, freqs[idx], amplitude, duration, window, normal, per_cycle,
                                   sign): idx for idx in chunks}
            for future in as_completed(futures):
                idx = futures[future]
                rows[idx] = future.result()
                done += idx.size
                if progress:
                    progress(done)
        return rows
    for idx in chunks:
        rows[idx] = sweep_chunk(p, freqs[idx], amplitude, duration, window, normal, per_cycle, sign)
        done += idx.size
        if progress:
            progress(done)
    return rows


# --- reference engine ----------------------------------------------------------------------------------------
def reference_point(p: RobotParams, freq_hz: float, amplitude: float, duration: float, window: float,
                    normal: str, sign: int = 1) -> np.ndarray:
    """Reference integrator at one frequency; same row layout as `sweep_chunk`."""
    from labrig.analysis.model.reference import ReferenceIntegrator
    try:
        run = ReferenceIntegrator(p, Drive.from_hz(amplitude, freq_hz, sign), duration, normal).run()
    except AnalysisError:
        return np.array([math.nan, math.nan, math.nan, math.nan, STATUS_BREAKDOWN, math.nan])
    first = run.first_slip_time
    d = run.diagnostics
    return np.array([run.mean_speed((duration - window, duration)), d.normal_force_min, d.max_lift,
                     d.negative_normal_fraction, STATUS_OK, -1.0 if first is None else first])


def _reference_sweep(p: RobotParams, freqs: np.ndarray, amplitude: float, duration: float, window: float,
                     normal: str, sign: int, progress: Progress | None, processes: int) -> np.ndarray:
    rows = np.empty((freqs.size, 6))
    if processes > 1 and freqs.size > 1:
        with _pool(min(processes, freqs.size)) as pool:
            futures = {pool.submit(reference_point, p, f, amplitude, duration, window, normal, sign): i
                       for i, f in enumerate(freqs)}
            for done, future in enumerate(as_completed(futures), start=1):
                rows[futures[future]] = future.result()
                if progress:
                    progress(done)
        return rows
    for i, f in enumerate(freqs):
        rows[i] = reference_point(p, f, amplitude, duration, window, normal, sign)
        if progress:
            progress(i + 1)
    return rows


# --- public API ----------------------------------------------------------------------------------------------
def sweep_details(p: RobotParams, freqs_hz: Sequence[float] | np.ndarray, amplitude: float,
                  duration: float = 2e-3, window: float = 1e-3, normal: str = "signed", *,
                  progress: Progress | None = None, engine: str = "fast", processes: int | None = None,
                  steps_per_cycle: int = DEFAULT_STEPS_PER_CYCLE, sign: int = 1) -> SweepResult:
    """Speed and diagnostics per frequency for the drive sign * A cos(2 pi f t), from rest at equilibrium.

    `progress(n)` is called with the number of frequencies done. `processes`: None runs in this process below
    POOL_THRESHOLD frequencies and on one worker per CPU above it; 1 always stays in this process; N > 1
    spreads chunks over N spawned worker processes (about 2 s of start-up).
    """
    freqs = _frequencies(freqs_hz)
    _check_protocol(float(amplitude), float(duration), float(window), normal, engine)
    if sign not in (1, -1):
        raise AnalysisError(f"drive sign {sign!r} must be +1 or -1 — use +1 for the paper's +A cos(omega t)")
    if int(steps_per_cycle) < 4:
        raise AnalysisError(f"steps_per_cycle={steps_per_cycle!r} is too coarse — use at least 4 (default 16)")
    if engine == "fast":
        workers = _resolve_processes(processes, freqs.size)
        rows = _fast_sweep(p, freqs, float(amplitude), float(duration), float(window), normal,
                           int(steps_per_cycle), sign, progress, workers)
    else:
        workers = 1 if processes is None else _resolve_processes(processes, freqs.size)
        rows = _reference_sweep(p, freqs, float(amplitude), float(duration), float(window), normal, sign,
                                progress, workers)
    first = rows[:, 5].copy()
    first[first < 0.0] = math.nan
    return SweepResult(freq_hz=freqs, speed=rows[:, 0].copy(), normal_force_min=rows[:, 1].copy(),
                       max_lift=rows[:, 2].copy(), negative_normal_fraction=rows[:, 3].copy(),
                       first_slip_time=first, status=rows[:, 4].astype(np.int8))


def sweep(p: RobotParams, freqs_hz: Sequence[float] | np.ndarray, amplitude: float, duration: float = 2e-3,
          window: float = 1e-3, normal: str = "signed", *, progress: Progress | None = None,
          engine: str = "fast", processes: int | None = None,
          steps_per_cycle: int = DEFAULT_STEPS_PER_CYCLE) -> np.ndarray:
    """Mean body speed (m/s) per frequency (Hz) over the last `window` of a `duration` run, drive +A cos(omega t).

    This is the paper's protocol (2 ms runs, speed over the last 1 ms). NaN marks a model breakdown.
    """
    return sweep_details(p, freqs_hz, amplitude, duration, window, normal, progress=progress, engine=engine,
                         processes=processes, steps_per_cycle=steps_per_cycle).speed


def default_processes() -> int:
    """Worker processes worth using on this machine (CPUs available to this process)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
