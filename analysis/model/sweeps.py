"""Speed-versus-frequency sweeps with the paper's protocol: drive +A cos(omega t), speed over the last window.

The fast engine runs compiled, in chunks, in this process or on worker threads for large sweeps (the compiled
loop releases the GIL); the reference engine runs the event-driven scipy integrator per frequency, optionally on
worker processes too. Both return the same `SweepResult`.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from labrig.analysis._jit import jit
from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.equilibrium import equilibrium_deflection
from labrig.analysis.model.fast import (
    STATUS_BREAKDOWN,
    STATUS_CHATTER,
    STATUS_OK,
    base_constants,
    run_constants,
    run_speed,
)
from labrig.analysis.model.fast_laws import LAW_CODES
from labrig.analysis.model.laws import NORMAL_MODES, unknown_law
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.resonances import resonances

if TYPE_CHECKING:
    import pandas as pd

#: Fast-engine (DOP853) steps per period of the current regime's own linear resonance (stick: f_theta; slip:
#: f_yp or f_yn), with at least a quarter as many per drive period, per contact law: the fewest that keep every
#: converged point of the paper's 1-kHz grid within 1e-3 of the reference for both profiles (bench/model_sweep.py
#: prints the figures; docs/model.md says why the laws differ).
STEPS_PER_CYCLE = {"signed": 14, "abs": 24, "unilateral": 32}
DEFAULT_STEPS_PER_CYCLE = STEPS_PER_CYCLE["signed"]
#: The same for steady-state runs (up to 50x the paper's 2 ms), per contact law: at the sweep's resolution the
#: per-period speeds of a sensitive response (60deg at 80 kHz) wander off the converged ones within a few ms;
#: from 32 steps on they agree with 40 to four digits (docs/model.md).
STEADY_STEPS_PER_CYCLE = {"signed": 32, "abs": 48, "unilateral": 64}
#: Relative change between the default and twice the resolution above which a point is "grazing": a
#: trajectory whose switching sequence depends on rounding (the reference's value moves with its tolerance).
GRAZING_RTOL = 1e-4
STATUS_GRAZING = 3
#: Frequencies per compiled call: small enough for a lively progress bar, large enough to amortise dispatch.
CHUNK_SIZE = 1024
#: From this many frequencies on, the fast engine uses one worker thread per CPU by default.
POOL_THRESHOLD = 2000
_MAX_EVENTS_PER_CYCLE = 200

ENGINES = ("fast", "reference")
STATUS_TEXT = {STATUS_OK: "ok", STATUS_BREAKDOWN: "breakdown", STATUS_CHATTER: "chatter", STATUS_GRAZING: "grazing"}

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
    status: np.ndarray  # 0 ok, 1 breakdown (theta left (0, pi/2)), 2 chattering, 3 grazing (if checked)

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
        raise AnalysisError(unknown_law(normal))
    if engine not in ENGINES:
        raise AnalysisError(f"unknown engine {engine!r} — use 'fast' or 'reference'")


# --- fast engine ---------------------------------------------------------------------------------------------
def _base_constants(p: RobotParams, normal: str) -> np.ndarray:
    return base_constants(p.mass, p.leg_length, p.theta0, p.kappa, p.mu_s, p.mu_k, p.g, p.damping,
                          equilibrium_deflection(p), LAW_CODES[normal])


def resolved_steps(normal: str, per_cycle: int | None) -> int:
    """The steps per resonance period to use: `per_cycle`, or the contact law's default when None."""
    return STEPS_PER_CYCLE.get(normal, DEFAULT_STEPS_PER_CYCLE) if per_cycle is None else int(per_cycle)


def steady_steps(normal: str, per_cycle: int | None) -> int:
    """The steps per resonance period of a steady-state run: `per_cycle`, or the law's STEADY_STEPS_PER_CYCLE."""
    return STEADY_STEPS_PER_CYCLE.get(normal, 2 * DEFAULT_STEPS_PER_CYCLE) if per_cycle is None else int(per_cycle)


def steps_per_cycle(p: RobotParams, omegas: np.ndarray, per_cycle: int = DEFAULT_STEPS_PER_CYCLE) -> np.ndarray:
    """Whole steps per drive period of each regime's grid, shape (n, 3): stick, slip with mu > 0, mu < 0.

    Each regime gets `per_cycle` steps per period of its own linear resonance (f_theta, f_yp, f_yn, exact
    linearisation) and at least max(4, per_cycle / 4) per drive period.
    """
    res = resonances(p)
    own = np.array([res.omega_theta, res.omega_yp_exact, res.omega_yn_exact])
    finite = np.isfinite(own) & (own > 0)
    own = np.where(finite, own, own[finite].max() if finite.any() else 0.0)
    omegas = np.asarray(omegas, dtype=float)
    drive = max(4, int(per_cycle) // 4)
    return np.maximum(drive, np.ceil(per_cycle * own[None, :] / omegas[:, None])).astype(np.int64)


@jit(nogil=True, error_model="numpy")
def _chunk_kernel(base, amplitude, sign, omegas, steps, duration, t_window, max_events, out):
    for i in range(omegas.size):
        omega = omegas[i]
        C = run_constants(base, amplitude, omega, sign, 0.0)
        max_ev = int(max_events * duration * omega / (2.0 * math.pi)) + 1000
        speed, n_min, lift, negative, status, first_slip, _switches, _t, _flight = run_speed(
            C, duration, t_window, steps[i], max_ev, np.empty(1))
        out[i, 0] = speed
        out[i, 1] = n_min
        out[i, 2] = lift
        out[i, 3] = negative
        out[i, 4] = status
        out[i, 5] = first_slip


def sweep_chunk(p: RobotParams, freqs_hz: np.ndarray, amplitude: float, duration: float, window: float,
                normal: str, per_cycle: int | None = None, sign: int = 1) -> np.ndarray:
    """Fast engine on one chunk, in this thread; rows (speed, N_min, max lift, fraction N<0, status, first slip).

    Top-level and picklable, so chunks can be farmed out to worker processes. The compiled loop releases
    the GIL, so threads may also run chunks side by side.
    """
    omegas = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
    out = np.empty((omegas.size, 6))
    steps = steps_per_cycle(p, omegas, resolved_steps(normal, per_cycle))
    _chunk_kernel(_base_constants(p, normal), float(amplitude), float(sign), omegas, steps, float(duration),
                  float(duration - window), float(_MAX_EVENTS_PER_CYCLE), out)
    out[:, 1] *= p.mass
    out[out[:, 4] != STATUS_OK, 1:4] = np.nan  # a broken run's force and lift extremes mean nothing
    return out


def periods_run(p: RobotParams, drive: Drive, duration: float, normal: str,
                per_cycle: int | None = None) -> tuple[np.ndarray, float, int]:
    """Fast engine for one drive: (body x at every drive period (NaN where not reached), time reached, status);
    `per_cycle` None is the steady-state default (`steady_steps`)."""
    _check_protocol(drive.amplitude, duration, duration, normal, "fast")
    omega = np.array([drive.omega])
    steps = steps_per_cycle(p, omega, steady_steps(normal, per_cycle))[0]
    C = run_constants(_base_constants(p, normal), drive.amplitude, drive.omega, float(drive.sign), drive.phase)
    x = np.full(int(math.floor(duration / drive.period * (1 + 1e-12))) + 1, np.nan)
    max_ev = int(_MAX_EVENTS_PER_CYCLE * duration / drive.period) + 1000
    result = run_speed(C, float(duration), 0.0, steps, max_ev, x)
    return x, float(result[7]), int(result[4])


def steady_chunk(p: RobotParams, freqs_hz: np.ndarray, amplitude: float, max_duration: float, normal: str,
                 per_cycle: int | None = None, sign: int = 1) -> np.ndarray:
    """Steady states of one chunk; rows (speed m/s, status index in STEADY_STATUSES, settled_at, breakdown_at,
    spread m/s).

    Top-level and picklable like `sweep_chunk`.
    """
    from labrig.analysis.model.steady import STEADY_STATUSES, _from_run

    out = np.empty((len(freqs_hz), 5))
    for i, f in enumerate(np.asarray(freqs_hz, dtype=float)):
        drive = Drive.from_hz(amplitude, f, sign)
        x, reached, status = periods_run(p, drive, max_duration, normal, per_cycle)
        state = _from_run(x, reached, status, drive.period, max_duration)
        out[i] = (state.speed, STEADY_STATUSES.index(state.status), state.settled_at,
                  math.nan if state.breakdown_at is None else state.breakdown_at, state.spread)
    return out


def _balanced_chunks(n: int, size: int) -> list[np.ndarray]:
    """Index chunks of about `size`, each spanning the whole range so chunks cost about the same.

    Depends only on n and size, so every executor gets the same chunks (and the same bits back).
    """
    count = max(1, math.ceil(n / size))
    return [np.arange(k, n, count) for k in range(count)]


def _pool(processes: int) -> ProcessPoolExecutor:
    # "spawn": a forked child of a process whose OpenMP/BLAS/OpenCV threads already ran can deadlock.
    return ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"))


def _resolve_processes(processes: int | None, count: int) -> int:
    if processes is None:
        return default_processes() if count >= POOL_THRESHOLD else 1
    if processes < 1:
        raise AnalysisError(f"processes={processes!r} must be at least 1 — use 1 to stay in this process")
    return processes


def run_chunks(work: Callable[[np.ndarray], np.ndarray], items: np.ndarray, width: int, chunk: int,
               executor: Executor | None, processes: int, progress: Progress | None,
               threads: bool = False) -> np.ndarray:
    """Rows of `work(items[idx])` over deterministic chunks, on `executor`, a local pool or this process.

    The local pool has `processes` workers: threads when `threads` (for work that releases the GIL: no start-up,
    nothing pickled), else spawned processes. `work` must be picklable (a partial of a top-level function) for
    process pools and Dask clients.
    """
    rows = np.empty((items.size, width))
    chunks = _balanced_chunks(items.size, chunk)
    if executor is None and processes > 1 and len(chunks) > 1:
        workers = min(processes, len(chunks))
        if not threads:
            with _pool(workers) as pool:
                return run_chunks(work, items, width, chunk, pool, 1, progress)
        pool = ThreadPoolExecutor(workers, thread_name_prefix="labrig-sweep")
        try:
            return run_chunks(work, items, width, chunk, pool, 1, progress)
        finally:  # on Ctrl-C, drop the queued chunks instead of finishing them
            pool.shutdown(wait=True, cancel_futures=True)
    done = 0
    if executor is None:
        for idx in chunks:
            rows[idx] = work(items[idx])
            done += idx.size
            if progress:
                progress(done)
        return rows
    futures = {executor.submit(work, items[idx]): idx for idx in chunks}
    for future in as_completed(futures):
        idx = futures[future]
        rows[idx] = future.result()
        done += idx.size
        if progress:
            progress(done)
    return rows


def _chunk_for(count: int, processes: int, executor: Executor | None, size: int) -> int:
    """Chunk size: CHUNK_SIZE, or smaller so that every local worker gets a chunk. Never larger: a running chunk is
    not interrupted, so its size bounds how long Ctrl-C waits (and how often progress moves)."""
    if executor is None and processes > 1:
        return max(1, min(size, CHUNK_SIZE, math.ceil(count / processes)))
    return size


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


def reference_chunk(p: RobotParams, freqs_hz: np.ndarray, amplitude: float, duration: float, window: float,
                    normal: str, sign: int = 1) -> np.ndarray:
    """`reference_point` over a chunk of frequencies (top-level and picklable)."""
    return np.array([reference_point(p, f, amplitude, duration, window, normal, sign) for f in freqs_hz])


# --- public API ----------------------------------------------------------------------------------------------
def _check_common(freqs_hz, amplitude: float, sign: int, per_cycle: int | None) -> np.ndarray:
    freqs = _frequencies(freqs_hz)
    if not (math.isfinite(amplitude) and amplitude >= 0.0):
        raise AnalysisError(f"drive amplitude {amplitude!r} m is not a non-negative number — give A >= 0 in metres")
    if sign not in (1, -1):
        raise AnalysisError(f"drive sign {sign!r} must be +1 or -1 — use +1 for the paper's +A cos(omega t)")
    if per_cycle is not None and int(per_cycle) < 4:
        raise AnalysisError(f"steps_per_cycle={per_cycle!r} is too coarse — use at least 4 (or leave it out for "
                            f"the contact law's default, {DEFAULT_STEPS_PER_CYCLE} for the paper's)")
    return freqs


def sweep_details(p: RobotParams, freqs_hz: Sequence[float] | np.ndarray, amplitude: float,
                  duration: float = 2e-3, window: float = 1e-3, normal: str = "signed", *,
                  progress: Progress | None = None, engine: str = "fast", processes: int | None = None,
                  steps_per_cycle: int | None = None, sign: int = 1,
                  executor: Executor | None = None, check_grazing: bool = False) -> SweepResult:
    """Speed and diagnostics per frequency for the drive sign * A cos(2 pi f t), from rest at equilibrium.

    `progress(n)` is called with the number of frequencies done. `executor` (any concurrent.futures
    Executor, e.g. a Dask client's) runs the chunks; without one, `processes`: None runs in this process
    below POOL_THRESHOLD frequencies and on one worker per CPU above it; 1 always stays in this process; N > 1
    uses N workers: threads for the fast engine (its compiled loop releases the GIL), spawned processes for the
    reference (about 2 s of start-up). Results are bit-identical either way.
    `check_grazing` (fast engine) reruns at twice the resolution and marks points whose speed moves by more
    than GRAZING_RTOL "grazing" (status 3), keeping the finer value: about 3x the cost.
    """
    freqs = _check_common(freqs_hz, float(amplitude), sign, steps_per_cycle)
    _check_protocol(float(amplitude), float(duration), float(window), normal, engine)
    per_cycle = resolved_steps(normal, steps_per_cycle)
    if engine == "fast":
        workers = _resolve_processes(processes, freqs.size)
        work = partial(sweep_chunk, p, amplitude=float(amplitude), duration=float(duration), window=float(window),
                       normal=normal, per_cycle=per_cycle, sign=sign)
        size = CHUNK_SIZE
    else:
        workers = 1 if processes is None else _resolve_processes(processes, freqs.size)
        work = partial(reference_chunk, p, amplitude=float(amplitude), duration=float(duration),
                       window=float(window), normal=normal, sign=sign)
        size = 1
    threads = engine == "fast"  # the compiled loop releases the GIL; the reference (scipy) does not
    rows = run_chunks(work, freqs, 6, _chunk_for(freqs.size, workers, executor, size), executor, workers,
                      progress, threads)
    if check_grazing and engine == "fast":
        rows = _mark_grazing(rows, run_chunks(partial(work, per_cycle=2 * per_cycle), freqs, 6,
                                              _chunk_for(freqs.size, workers, executor, size), executor, workers,
                                              None, threads))
    first = rows[:, 5].copy()
    first[first < 0.0] = math.nan
    return SweepResult(freq_hz=freqs, speed=rows[:, 0].copy(), normal_force_min=rows[:, 1].copy(),
                       max_lift=rows[:, 2].copy(), negative_normal_fraction=rows[:, 3].copy(),
                       first_slip_time=first, status=rows[:, 4].astype(np.int8))


def _mark_grazing(rows: np.ndarray, finer: np.ndarray) -> np.ndarray:
    """The finer rows, with status GRAZING where the speed moved by more than GRAZING_RTOL between them."""
    moved = np.abs(finer[:, 0] - rows[:, 0]) > GRAZING_RTOL * np.abs(finer[:, 0]) + 1e-12
    out = finer.copy()
    out[moved & (finer[:, 4] == STATUS_OK), 4] = STATUS_GRAZING
    return out


def sweep(p: RobotParams, freqs_hz: Sequence[float] | np.ndarray, amplitude: float, duration: float = 2e-3,
          window: float = 1e-3, normal: str = "signed", *, progress: Progress | None = None,
          engine: str = "fast", processes: int | None = None,
          steps_per_cycle: int | None = None, executor: Executor | None = None) -> np.ndarray:
    """Mean body speed (m/s) per frequency (Hz) over the last `window` of a `duration` run, drive +A cos(omega t).

    This is the paper's protocol (2 ms runs, speed over the last 1 ms): a transient from rest, not the steady
    state (see `steady_state`). NaN marks a model breakdown.
    """
    return sweep_details(p, freqs_hz, amplitude, duration, window, normal, progress=progress, engine=engine,
                         processes=processes, steps_per_cycle=steps_per_cycle, executor=executor).speed


@dataclass(frozen=True)
class SteadySweep:
    """Steady-state speed per frequency (m/s, NaN unless status is "steady"); see `analysis.model.steady`."""

    freq_hz: np.ndarray
    speed: np.ndarray
    status: np.ndarray  # strings from STEADY_STATUSES
    settled_at: np.ndarray  # s, NaN unless steady
    breakdown_at: np.ndarray  # s, NaN unless broken down
    spread: np.ndarray  # m/s, largest 1-ms block deviation from the steady speed (NaN unless steady)
    max_duration: float

    def to_frame(self) -> pd.DataFrame:
        """Table with unit-carrying column names, as `labrig predict --steady` writes it."""
        import pandas as pd
        return pd.DataFrame({"freq_hz": self.freq_hz, "speed_mm_s": self.speed * 1e3, "status": self.status,
                             "settled_at_ms": self.settled_at * 1e3, "breakdown_at_ms": self.breakdown_at * 1e3,
                             "spread_mm_s": self.spread * 1e3})


def steady_sweep(p: RobotParams, freqs_hz: Sequence[float] | np.ndarray, amplitude: float, *,
                 max_duration: float = 0.1, normal: str = "signed", progress: Progress | None = None,
                 processes: int | None = None, steps_per_cycle: int | None = None, sign: int = 1,
                 executor: Executor | None = None) -> SteadySweep:
    """`steady_state` at every frequency (fast engine), chunked like `sweep_details`."""
    from labrig.analysis.model.steady import STEADY_STATUSES, _check

    freqs = _check_common(freqs_hz, float(amplitude), sign, steps_per_cycle)
    _check_protocol(float(amplitude), float(max_duration), float(max_duration), normal, "fast")
    for f in (freqs.min(), freqs.max()):
        _check(float(max_duration), Drive.from_hz(float(amplitude), float(f)))
    workers = _resolve_processes(processes, int(freqs.size * max_duration / 2e-3))
    work = partial(steady_chunk, p, amplitude=float(amplitude), max_duration=float(max_duration), normal=normal,
                   per_cycle=steady_steps(normal, steps_per_cycle), sign=sign)
    rows = run_chunks(work, freqs, 5, _chunk_for(freqs.size, workers, executor, 16), executor, workers, progress,
                      threads=True)
    status = np.array([STEADY_STATUSES[int(k)] for k in rows[:, 1]], dtype=object)
    return SteadySweep(freqs, rows[:, 0].copy(), status, rows[:, 2].copy(), rows[:, 3].copy(), rows[:, 4].copy(),
                       float(max_duration))


def default_processes() -> int:
    """Worker processes worth using on this machine (CPUs available to this process)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
