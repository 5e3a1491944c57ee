"""The paper's full model sweep with the fast engine, checked against the reference integrator in the same run.

Usage: python bench/model_sweep.py [--normal signed] [--processes N] [--quick]

For both robot profiles at 75 V (A = 1e-8 m), drive +A cos(omega t), 2 ms runs, speed over the last 1 ms:
  1. numba compile time, in a subprocess with an empty cache (reported apart from the sweep);
  2. the warm full sweep of the 60deg profile: 90,001 frequencies, 10-100 kHz in 1 Hz steps
     (target: at most 30 s wall);
  3. the reference integrator (scipy DOP853) on the 91-frequency 1-kHz grid at rtol 1e-13, 1e-12 (its
     default) and 1e-11: a point whose reference value moves by more than 1e-4 between any two of them is a
     grazing point where the reference itself is not converged; it is excluded from the error figures and
     listed with its values (two tolerances are not enough: at 82 kHz 1e-11 and 1e-12 agree, 1e-13 does not);
  4. the fast engine on the same grid: median, 90th percentile and max relative error against the rtol-1e-13
     reference over the other points (targets: max <= 1e-3, median <= 1e-5), and the points its own
     resolution check (`check_grazing`) marks;
  5. the speed-up of the fast engine over the reference, both on the same number of workers (threads for the
     fast engine, whose compiled loop releases the GIL; processes for the reference);
  6. physics figures docs/model.md quotes: transient against steady state with and without damping, lift-off.
`--quick` shrinks the full sweep to 9,001 frequencies and the grid to 19 points, to try the script out.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from labrig.analysis.model import sweep, sweep_details
from labrig.analysis.model.laws import LAWS
from labrig.analysis.model.sweeps import default_processes, reference_chunk, run_chunks
from labrig.robot import load_robot

_COMPILE_SNIPPET = (
    "import time; t0 = time.perf_counter(); "
    "from labrig.analysis.model import RobotParams, sweep; "
    "p = RobotParams(mass=2.7e-4, leg_length=2.7e-3, theta0=1.0, kappa=25.58, mu_s=0.36, mu_k=0.32); "
    "t1 = time.perf_counter(); sweep(p, [30e3], 1e-8, processes=1); "
    "print(time.perf_counter() - t1, t1 - t0)"
)
#: Relative change of the reference between any two of rtol 1e-11, 1e-12, 1e-13 that marks it as not converged.
REFERENCE_SPREAD = 1e-4


def cold_compile_seconds() -> tuple[float, float]:
    """(first-call time with an empty numba cache, import time) measured in a fresh interpreter."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        done = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env, check=True,
                              capture_output=True, text=True)
    first, imported = (float(v) for v in done.stdout.split())
    return first, imported


def reference(p, freqs: np.ndarray, normal: str, rtol: float, processes: int) -> np.ndarray:  # noqa: ANN001
    """Reference speeds (m/s) on worker processes at relative tolerance rtol."""
    from functools import partial

    work = partial(_reference_rows, p, normal=normal, rtol=rtol)
    return run_chunks(work, freqs, 1, 1, None, processes, None)[:, 0]


def _reference_rows(p, freqs: np.ndarray, normal: str, rtol: float) -> np.ndarray:  # noqa: ANN001
    from labrig.analysis.model import Drive
    from labrig.analysis.model.reference import ReferenceIntegrator

    if rtol == 1e-12:  # the reference's default tolerance: the same call the sweeps make
        return reference_chunk(p, freqs, 1e-8, 2e-3, 1e-3, normal)[:, :1]
    out = []
    for f in freqs:
        try:
            run = ReferenceIntegrator(p, Drive.from_hz(1e-8, f), 2e-3, normal, rtol=rtol).run()
            out.append([run.mean_speed((1e-3, 2e-3))])
        except Exception:  # noqa: BLE001 - a failed reference run counts as not converged
            out.append([np.nan])
    return np.array(out)


def accuracy(name: str, normal: str, grid: np.ndarray, processes: int) -> tuple[float, float]:
    """Print the error figures of one profile; returns (reference wall s, fast wall s) on the grid."""
    p = load_robot(name).params
    began = time.perf_counter()
    default = reference(p, grid, normal, 1e-12, processes)
    ref_wall = time.perf_counter() - began
    tight = reference(p, grid, normal, 1e-13, processes)
    loose = reference(p, grid, normal, 1e-11, processes)
    began = time.perf_counter()
    fast = sweep_details(p, grid, 1e-8, normal=normal, processes=1)
    fast_wall = time.perf_counter() - began
    flagged = sweep_details(p, grid, 1e-8, normal=normal, processes=1, check_grazing=True).status == 3
    runs = np.vstack([tight, default, loose])
    moved = (runs.max(axis=0) - runs.min(axis=0)) / np.abs(tight)
    excluded = ~(moved <= REFERENCE_SPREAD)  # NaN counts as not converged
    rel = np.abs(fast.speed / tight - 1)[~excluded]
    med, p90, worst = np.median(rel), np.percentile(rel, 90), np.max(rel)
    at = grid[~excluded][np.argmax(rel)] / 1e3
    ok = worst <= 1e-3 and med <= 1e-5
    print(f"{name} ({normal}): {grid.size - excluded.sum()} of {grid.size} points: relative error median "
          f"{med:.2e}, 90th percentile {p90:.2e}, max {worst:.2e} (at {at:g} kHz); targets max <= 1e-3, "
          f"median <= 1e-5: {'PASS' if ok else 'FAIL'}")
    for f, a, b, c, v in zip(grid[excluded], tight[excluded], default[excluded], loose[excluded],
                             fast.speed[excluded]):
        print(f"  excluded {f / 1e3:g} kHz: reference not converged (grazing): rtol 1e-13 / 1e-12 / 1e-11 give "
              f"{a * 1e3:.5f} / {b * 1e3:.5f} / {c * 1e3:.5f} mm/s (fast engine {v * 1e3:.5f})")
    if flagged.any():
        print(f"  fast engine's resolution check marks grazing: {', '.join(f'{f / 1e3:g}' for f in grid[flagged])} kHz")
    return ref_wall, fast_wall


def physics() -> None:
    """Transient against steady state, damping and lift-off at the 60deg profile's features (fast engine)."""
    from labrig.analysis.model import Drive, steady_state

    p = load_robot("60deg").params
    for f_khz, zeta in ((35, 0.0), (35, 5e-6), (35, 1e-5), (35, 2e-5), (80, 0.0), (20, 0.0)):
        q = p.model_copy(update={"damping": zeta})
        drive = Drive.from_hz(1e-8, f_khz * 1e3)
        state = steady_state(q, drive)
        transient = sweep(q, [f_khz * 1e3], 1e-8)[0]
        tail = (f"breaks down at {state.breakdown_at * 1e3:.2f} ms" if state.status == "breakdown" else
                f"{state.status}: {state.speed * 1e3:.3f} mm/s, settled at {state.settled_at * 1e3:.3g} ms, "
                f"1-ms blocks within {state.spread * 1e3:.2g} mm/s" if state.status == "steady" else state.status)
        print(f"60deg {f_khz} kHz, damping {zeta:g} N m s/rad: paper's 2-ms transient {transient * 1e3:.3f} mm/s; "
              f"steady state (100 ms) {tail}")
    for f_khz in (35, 80):
        lifted = sweep_details(p, [f_khz * 1e3], 1e-8, normal="unilateral")
        print(f"60deg {f_khz} kHz, unilateral (tip may lift off): 2-ms transient {lifted.speed[0] * 1e3:.3f} mm/s, "
              f"max lift {lifted.max_lift[0]:.3g} m")


def _cpu_seconds() -> float:
    """User + system CPU time of this process (all its threads) and its finished children (process pools)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--normal", default="signed", choices=tuple(LAWS))
    parser.add_argument("--processes", type=int, default=default_processes())
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()

    step_hz, grid_step = (10.0, 5e3) if args.quick else (1.0, 1e3)
    full = np.arange(10e3, 100e3 + step_hz / 2, step_hz)
    grid = np.arange(10e3, 100e3 + 1.0, grid_step)
    print(f"A = 1e-08 m, {args.processes} workers (fast engine: threads, reference: processes), {os.cpu_count()} "
          f"CPUs, load average {os.getloadavg()[0]:.2f} (other jobs share the machine: wall times are upper bounds)")
    compile_s, import_s = cold_compile_seconds()
    print(f"compile (empty numba cache, fresh process): {compile_s:.1f} s  [import {import_s:.2f} s]")
    p60 = load_robot("60deg").params
    sweep(p60, [30e3, 60e3], 1e-8, processes=1, normal=args.normal)
    began, cpu0 = time.perf_counter(), _cpu_seconds()
    sweep(p60, full, 1e-8, processes=args.processes, normal=args.normal)
    fast_wall, fast_cpu = time.perf_counter() - began, _cpu_seconds() - cpu0
    print(f"full sweep 60deg: {full.size:,} frequencies in {fast_wall:.1f} s wall "
          f"({fast_wall / full.size * 1e3:.3f} ms per frequency), target <= 30 s: "
          f"{'PASS' if fast_wall <= 30.0 else 'FAIL'}; CPU {fast_cpu:.1f} s over all workers, i.e. "
          f"{fast_cpu / args.processes:.1f} s wall on {args.processes} idle cores")
    physics()
    walls = [accuracy(name, args.normal, grid, args.processes) for name in ("60deg", "45deg")]
    ref_per_point = sum(w[0] for w in walls) / (2 * grid.size)
    speedup = ref_per_point / (fast_wall / full.size)
    print(f"reference: {ref_per_point:.2f} s wall per frequency on {args.processes} workers; speed-up of the fast "
          f"engine (full sweep, same workers): {speedup:,.0f}x; the reference would need "
          f"{ref_per_point * full.size / 3600:.1f} h for the full sweep")


if __name__ == "__main__":
    main()
