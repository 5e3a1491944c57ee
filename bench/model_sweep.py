"""The paper's full model sweep with the fast engine, checked against the reference integrator in the same run.

Usage: python bench/model_sweep.py [--robot 60deg] [--processes N] [--quick]

Measures, for the robot's profile at 75 V (A = 1e-8 m), drive +A cos(omega t), 2 ms runs, speed over the
last 1 ms:
  1. numba compile time, in a subprocess with an empty cache (reported apart from the sweep);
  2. the warm full sweep: 90,001 frequencies, 10-100 kHz in 1 Hz steps (target: at most 60 s wall);
  3. the reference integrator (scipy DOP853, rtol 1e-12) on the 91-frequency 1-kHz sample, on worker
     processes, and the fast engine on the same sample: median relative error (target: at most 1e-4);
  4. forward and backward peak frequencies of both (target: within +-0.5 kHz of the reference);
  5. the speed-up of the fast engine over the reference, both on the same number of worker processes.
`--quick` shrinks the sweep to 9,001 frequencies and the sample to 19, to try the script out.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from labrig.analysis.model import sweep
from labrig.analysis.model.sweeps import default_processes
from labrig.robot import load_robot

_COMPILE_SNIPPET = (
    "import time; t0 = time.perf_counter(); "
    "from labrig.analysis.model import RobotParams, sweep; "
    "p = RobotParams(mass=2.7e-4, leg_length=2.7e-3, theta0=1.0, kappa=25.58, mu_s=0.36, mu_k=0.32); "
    "t1 = time.perf_counter(); sweep(p, [30e3], 1e-8, processes=1); "
    "print(time.perf_counter() - t1, t1 - t0)"
)


def cold_compile_seconds() -> tuple[float, float]:
    """(first-call time with an empty numba cache, import time) measured in a fresh interpreter."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        done = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env, check=True,
                              capture_output=True, text=True)
    first, imported = (float(v) for v in done.stdout.split())
    return first, imported


def peak_khz(freqs: np.ndarray, speeds: np.ndarray) -> tuple[float, float]:
    """Frequencies (kHz) of the strongest forward and the strongest backward speed."""
    return freqs[np.nanargmax(speeds)] / 1e3, freqs[np.nanargmin(speeds)] / 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="60deg")
    parser.add_argument("--processes", type=int, default=default_processes())
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()

    profile = load_robot(args.robot)
    p, amplitude = profile.params, profile.amplitude_for(75.0)
    step_hz, sample_step = (10.0, 5e3) if args.quick else (1.0, 1e3)
    full = np.arange(10e3, 100e3 + step_hz / 2, step_hz)
    sample = np.arange(10e3, 100e3 + 1.0, sample_step)
    print(f"robot {profile.name}, A = {amplitude:.3g} m, {args.processes} worker processes, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")

    compile_s, import_s = cold_compile_seconds()
    print(f"compile (empty numba cache, fresh process): {compile_s:.1f} s  [import {import_s:.2f} s]")
    began = time.perf_counter()
    sweep(p, [30e3, 60e3], amplitude, processes=1)
    print(f"first call here (cache load): {time.perf_counter() - began:.2f} s")

    began = time.perf_counter()
    speeds = sweep(p, full, amplitude, processes=args.processes)
    fast_wall = time.perf_counter() - began
    print(f"full sweep: {full.size:,} frequencies in {fast_wall:.1f} s wall "
          f"({fast_wall / full.size * 1e3:.3f} ms per frequency), target <= 60 s: "
          f"{'PASS' if fast_wall <= 60.0 else 'FAIL'}")

    began = time.perf_counter()
    reference = sweep(p, sample, amplitude, engine="reference", processes=args.processes)
    ref_wall = time.perf_counter() - began
    fast_sample = sweep(p, sample, amplitude, processes=1)
    rel = np.abs(fast_sample / reference - 1.0)
    median = float(np.nanmedian(rel))
    print(f"reference: {sample.size} frequencies in {ref_wall:.1f} s wall "
          f"({ref_wall / sample.size:.2f} s per frequency)")
    print(f"relative error of the fast engine on the sample: median {median:.2e}, "
          f"90th percentile {np.nanpercentile(rel, 90):.2e}, max {np.nanmax(rel):.2e} "
          f"(at {sample[np.nanargmax(rel)] / 1e3:g} kHz); target median <= 1e-4: "
          f"{'PASS' if median <= 1e-4 else 'FAIL'}")

    ref_fwd, ref_bwd = peak_khz(sample, reference)
    full_fwd, full_bwd = peak_khz(full, speeds)
    sample_fwd, sample_bwd = peak_khz(sample, fast_sample)
    ok = abs(full_fwd - ref_fwd) <= 0.5 and abs(full_bwd - ref_bwd) <= 0.5
    print(f"forward peak: reference {ref_fwd:g} kHz ({np.nanmax(reference) * 1e3:.2f} mm/s), "
          f"fast sample {sample_fwd:g} kHz, full sweep {full_fwd:.3f} kHz ({np.nanmax(speeds) * 1e3:.2f} mm/s)")
    print(f"backward peak: reference {ref_bwd:g} kHz ({np.nanmin(reference) * 1e3:.2f} mm/s), "
          f"fast sample {sample_bwd:g} kHz, full sweep {full_bwd:.3f} kHz ({np.nanmin(speeds) * 1e3:.2f} mm/s)")
    print(f"peaks within +-0.5 kHz of the reference: {'PASS' if ok else 'FAIL'}")

    speedup = (ref_wall / sample.size) / (fast_wall / full.size)
    print(f"speed-up over the reference (same {args.processes} workers): {speedup:,.0f}x; the reference would "
          f"need {ref_wall / sample.size * full.size / 3600:.1f} h for the full sweep")


if __name__ == "__main__":
    main()
