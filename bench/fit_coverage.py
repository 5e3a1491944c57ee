"""Coverage of `labrig fit`'s uncertainties on seeded exact-form sim sessions (known truth).

Each session is what `labrig run-sweep --bench sim-exact --robot 60deg --seed N` records, generated through the
same sim-robot speed function and scatter the runner's sim world uses (`SimRobot.speed_mm_s` with the visit
count the world keeps: repeat r is the r-th drive at a frequency), without filming and tracking the dot, which
only adds the tracking error (~0.01 mm/s here, far below the 0.3 mm/s + 5 % scatter) and ~6 min per session.
Every session is fitted for kappa and for kappa + amplitude (`fit_speed_curve`, the function `labrig fit` calls);
the script prints per parameter the fraction whose ±2σ (profile interval, each side its own) holds the truth, the
median 1σ relative width, χ² at the optimum against χ² at the truth (the fit's own objective; never above), the
nested check (κ + amplitude never above κ alone) and the time per fit. Exits 1 and prints FAIL when a target
is missed.

    python bench/fit_coverage.py [--sessions 20] [--start 20k --stop 50k --step 2k] [--repeats 3]
    python bench/fit_coverage.py --tracking SESSION   # what filming and tracking add, on a recorded sim session
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
import pandas as pd

from labrig.analysis.compare import aggregate_repeats
from labrig.analysis.fit import FitResult, fit_speed_curve
from labrig.bench_file import load_bench
from labrig.cli.sweep_cmds import seeded_bench
from labrig.robot import load_robot
from labrig.simworld.robot import SimRobot
from labrig.units import parse_quantity

TARGETS = {"kappa": 0.90, "amplitude": 0.85}
WIDTH_TARGETS = {"kappa": 0.01, "amplitude": 0.05}


def session(seed: int, freqs: np.ndarray, repeats: int, volts: float) -> tuple[pd.DataFrame, dict[str, float]]:
    """The speeds an exact-form sim session of this seed records, and its truth."""
    profile = load_robot("60deg")
    gap = seeded_bench(load_bench("sim-exact"), seed).sim
    assert gap is not None
    robot = SimRobot(profile.params, profile.drive_amplitude_per_volt, gap, profile.name)
    rows = [{"run": r, "freq_hz": f, "speed_mm_s": robot.speed_mm_s(float(f), volts, r)}
            for r in range(1, repeats + 1) for f in freqs]
    return pd.DataFrame(rows), {"kappa": robot.true_params.kappa, "amplitude": profile.amplitude_for(volts)}


def covers(result: FitResult, name: str, truth: float, k: float = 2.0) -> bool:
    e = result.estimate(name)
    if e is None or e.err_lo is None or e.err_hi is None:
        return False
    return e.value - k * e.err_lo <= truth <= e.value + k * e.err_hi


def tracking_error(folder: str) -> int:
    """Tracked speed against the sim robot's true speed of every step of a recorded sim session."""
    import json
    from pathlib import Path

    root = Path(folder)
    true = {}
    for line in (root / "steps.jsonl").read_text().splitlines():
        record = json.loads(line)
        if record.get("sim_true_speed_mm_s") is not None:
            true[(record["run"], record["freq_hz"])] = record["sim_true_speed_mm_s"]
    speeds = pd.read_csv(root / "speeds.csv")
    diff = np.array([row.speed_mm_s - true[(row.run, row.freq_hz)] for row in speeds.itertuples()
                     if (row.run, row.freq_hz) in true and np.isfinite(row.speed_mm_s)])
    if diff.size == 0:
        print(f"{root.name}: no step with both a tracked and a true speed (not a sim session?)")
        return 1
    print(f"{root.name}: tracked - true speed over {diff.size} steps: rms {np.sqrt(np.mean(diff**2)):.4f} mm/s, "
          f"max |d| {np.max(np.abs(diff)):.4f} mm/s")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracking", metavar="SESSION", help="only print what tracking adds on a sim session")
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument("--start", default="20k")
    parser.add_argument("--stop", default="50k")
    parser.add_argument("--step", default="2k")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--volts", type=float, default=75.0)
    args = parser.parse_args()
    if args.tracking:
        return tracking_error(args.tracking)
    start, stop = parse_quantity(args.start, "Hz", "--start"), parse_quantity(args.stop, "Hz", "--stop")
    freqs = np.arange(start, stop + 1e-6, parse_quantity(args.step, "Hz", "--step"))
    profile = load_robot("60deg")
    amplitude = profile.amplitude_for(args.volts)
    print(f"exact-form sim sessions (bench sim-exact, robot 60deg): {args.sessions} seeds from {args.first_seed}, "
          f"{freqs.size} frequencies {freqs[0] / 1e3:g}-{freqs[-1] / 1e3:g} kHz, {args.repeats} repeats, "
          f"{args.volts:g} V")
    fits = {"kappa": ("kappa",), "kappa+amplitude": ("kappa", "amplitude")}
    hits: dict[tuple[str, str], list[bool]] = {}
    widths: dict[tuple[str, str], list[float]] = {}
    times: dict[str, list[float]] = {k: [] for k in fits}
    above_truth = 0
    nested_up = 0
    rejected = 0
    print(f"{'seed':>4} {'fit':<16} {'χ² opt':>8} {'χ² truth':>8} {'scan min':>8} {'p':>7} {'κ z':>7} "
          f"{'A z':>7} {'s':>6}")
    for seed in range(args.first_seed, args.first_seed + args.sessions):
        speeds, truth = session(seed, freqs, args.repeats, args.volts)
        curve = aggregate_repeats(speeds)
        chi2_kappa = None
        for label, params in fits.items():
            t0 = time.perf_counter()
            result = fit_speed_curve(curve, profile.params, amplitude, fit=params, reference=truth)
            times[label].append(time.perf_counter() - t0)
            zs = {}
            for name in params:
                e = result.estimate(name)
                hits.setdefault((label, name), []).append(covers(result, name, truth[name]))
                if e is not None and e.err is not None:
                    widths.setdefault((label, name), []).append(e.err / e.value)
                    side = e.err_hi if truth[name] > e.value else e.err_lo
                    zs[name] = (truth[name] - e.value) / side if side else float("nan")
            reference = result.chi2_reference if result.chi2_reference is not None else float("nan")
            above_truth += int(not result.chi2 <= reference + 1e-9)
            rejected += int(result.model_form_rejected)
            if chi2_kappa is None:
                chi2_kappa = result.chi2
            else:
                nested_up += int(result.chi2 > chi2_kappa + 1e-9)
            print(f"{seed:>4} {label:<16} {result.chi2:8.2f} {reference:8.2f} {result.chi2_scan_min:8.2f} "
                  f"{result.p_value or float('nan'):7.3f} {zs.get('kappa', float('nan')):+7.2f} "
                  f"{zs.get('amplitude', float('nan')):+7.2f} {times[label][-1]:6.1f}", flush=True)
    ok = True
    print("\ncoverage of ±2σ (truth inside the profile interval's 2σ), median 1σ relative width:")
    for (label, name), got in hits.items():
        fraction = float(np.mean(got))
        width = statistics.median(widths.get((label, name), [float("nan")]))
        good = fraction >= TARGETS[name] and width <= WIDTH_TARGETS[name]
        ok &= good
        print(f"  {label:<16} {name:<9} {sum(got)}/{len(got)} = {fraction:5.1%} (target >= {TARGETS[name]:.0%}), "
              f"median 1σ {width:.3%} (target <= {WIDTH_TARGETS[name]:.0%}): {'PASS' if good else 'FAIL'}")
    print(f"χ² at the optimum above χ² at the truth: {above_truth} of {sum(len(t) for t in times.values())} fits: "
          f"{'PASS' if above_truth == 0 else 'FAIL'}")
    print(f"κ + amplitude fit above its κ-only fit: {nested_up} of {args.sessions}: "
          f"{'PASS' if nested_up == 0 else 'FAIL'}")
    print(f"model form rejected (p < 1e-3) on these exact-form sessions: {rejected} of "
          f"{sum(len(t) for t in times.values())} fits")
    for label, ts in times.items():
        print(f"time per fit, {label}: median {statistics.median(ts):.1f} s (max {max(ts):.1f} s; a shared, loaded "
              "2-core machine reads slow)")
    ok &= above_truth == 0 and nested_up == 0 and args.sessions >= 20
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
