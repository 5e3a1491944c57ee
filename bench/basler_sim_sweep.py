"""A sim sweep filmed through pylon's emulated Basler camera: tracked speed per step against the sim robot's.

Usage: python bench/basler_sim_sweep.py [--steps 5] [--settle 0.2] [--record 0.5]   (needs the basler extra)
The steps are 1 kHz apart from one step below the sim robot's fastest frequency (its mean speed at the plan's
drive, searched on a 0.5-kHz grid over 10-100 kHz: 31 kHz for the 60 deg robot), so the sweep films the
profile's fastest step and the step before it. Prints, per step, the simulated robot's true speed, the speed
tracked from the video the emulated camera grabbed, and their difference; then the worst difference, and FAIL
if any step exceeds 1 % + 0.05 mm/s or has no speed.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("PYLON_CAMEMU", "1")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from labrig.bench_file import BenchConfig, load_bench  # noqa: E402
from labrig.plan import SweepPlan  # noqa: E402
from labrig.robot import RobotProfile, load_robot  # noqa: E402
from labrig.simworld.robot import SimRobot  # noqa: E402
from labrig.sweep import create_session, predictions_table, run_session, tracking_options  # noqa: E402

SIM_TOML = Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "sim.toml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--settle", type=float, default=0.2)
    parser.add_argument("--record", type=float, default=0.5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bench_file = Path(tmp) / "basler-sim.toml"
        basler = 'backend = "basler"\nexposure_us = 1000.0'
        bench_file.write_text(SIM_TOML.read_text().replace('backend = "sim"', basler))
        bench = load_bench(bench_file)
        profile = load_robot("60deg")
        fastest_hz = fastest_frequency_hz(bench, profile)
        plan = SweepPlan(start_hz=fastest_hz - 1e3, stop_hz=fastest_hz + (args.steps - 2) * 1e3, step_hz=1e3,
                         repeats=1, settle_s=args.settle, record_s=args.record)
        print(f"sim robot's fastest step: {fastest_hz / 1e3:g} kHz")
        session = create_session(Path(tmp), "60deg", profile, bench, plan, tracking_options(bench))
        session.write_predictions(predictions_table(profile, plan))
        run_session(session, command="bench/basler_sim_sweep.py")
        print(f"camera: {session.manifest.instruments['camera']}")
        speeds = pd.read_csv(session.path / "speeds.csv").set_index("step_id")["speed_mm_s"]
        worst = 0.0
        failed = False
        for record in session.steps():
            truth, tracked = record.sim_true_speed_mm_s, float(speeds[record.step_id])
            excess = abs(tracked - truth) - (0.01 * abs(truth) + 0.05) if np.isfinite(tracked) else np.inf
            failed = failed or excess > 0
            worst = max(worst, abs(tracked - truth) / max(abs(truth), 1e-9))
            print(f"{record.freq_hz / 1e3:6.1f} kHz  true {truth:+8.3f} mm/s  tracked {tracked:+8.3f} mm/s  "
                  f"difference {tracked - truth:+.3f} mm/s ({100 * (tracked - truth) / truth:+.2f} %)"
                  f"{'  FAIL' if excess > 0 else ''}")
        print(f"worst relative difference: {100 * worst:.2f} % (tolerance 1 % + 0.05 mm/s)"
              f"{': FAIL' if failed else ''}")


def fastest_frequency_hz(bench: BenchConfig, profile: RobotProfile) -> float:
    """The frequency (0.5-kHz grid, 10-100 kHz) at which the sim bench's robot of `profile` walks fastest."""
    assert bench.sim is not None
    robot = SimRobot(profile.params, profile.drive_amplitude_per_volt, bench.sim, profile.name)
    volts = SweepPlan(start_hz=30e3, stop_hz=30e3, step_hz=1e3).volts
    grid = np.arange(10e3, 100e3 + 1, 500.0)
    speeds = [abs(robot.mean_speed_mm_s(float(f), volts)) for f in grid]
    return float(grid[int(np.argmax(speeds))])


if __name__ == "__main__":
    main()
