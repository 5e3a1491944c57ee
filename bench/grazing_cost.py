"""What the grazing check (`sweep_details(check_grazing=True)`: a rerun at twice the resolution) costs.

Prints, in one run, the time of the paper's 1-kHz grid (10-100 kHz, 91 frequencies) and of one fit-sized sweep
(20-50 kHz in 2-kHz steps) with and without the check, their ratio, the grazing frequencies it marks, and what a
single sim-robot drive (one frequency) costs either way. Where the check is on by default: `labrig predict` (grids
up to its GRAZING_CHECK_MAX) and the sim robot (`SimRobot`, cached per drive). Fits leave it off: their smooth
surface takes grazing and chaotic frequencies as the model's own scatter (docs/model.md, "Fits"), and the check
would triple every model evaluation.

    python bench/grazing_cost.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from labrig.analysis.model import sweep_details
from labrig.robot import load_robot


def best_time(run, repeats: int) -> float:  # noqa: ANN001
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    profile = load_robot("60deg")
    amplitude = profile.amplitude_for(75.0)
    sweep_details(profile.params, [30e3], amplitude, processes=1, check_grazing=True)  # compile outside the timing
    grids = {"paper grid 10-100 kHz, 1 kHz (91)": np.arange(10e3, 100e3 + 1, 1e3),
             "fit-sized 20-50 kHz, 2 kHz (16)": np.arange(20e3, 50e3 + 1, 2e3),
             "one sim-robot drive (1)": np.array([31e3])}
    print(f"grazing check cost, robot 60deg at 75 V (best of {args.repeats}; a shared machine reads slow, the "
          "ratio is the figure)")
    for label, freqs in grids.items():
        plain = best_time(lambda f=freqs: sweep_details(profile.params, f, amplitude, processes=1), args.repeats)
        checked = best_time(lambda f=freqs: sweep_details(profile.params, f, amplitude, processes=1,
                                                           check_grazing=True), args.repeats)
        marked = sweep_details(profile.params, freqs, amplitude, processes=1, check_grazing=True).status == 3
        names = ", ".join(f"{f / 1e3:g} kHz" for f in freqs[marked]) or "none"
        print(f"  {label:<36} off {plain * 1e3:8.1f} ms, on {checked * 1e3:8.1f} ms: x{checked / plain:.2f}; "
              f"grazing: {names}")


if __name__ == "__main__":
    main()
