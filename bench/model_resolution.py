"""Why the fast engine's default resolutions: its error against a converged run of itself, per steps_per_cycle.

Usage: python bench/model_resolution.py [--normal signed] [--per-cycle 12 13 14 16 20]

For both robot profiles at 75 V (A = 1e-8 m), the paper's protocol (2-ms runs, speed over the last 1 ms) on the
91-point 1-kHz grid 10-100 kHz:
  1. "converged" = the fast engine at 48 and at 64 steps per cycle; a point where the two differ by more than 1e-4
     is grazing (its value depends on rounding) and is left out, listed;
  2. for each steps_per_cycle: median, 90th percentile and max relative error against the 64-step run, the
     points above 1e-3, and its time relative to the default's (one thread; median of paired rounds).
Then the steady state of 60deg at 80 kHz (100 ms, a sensitive, slowly modulated response) per steps_per_cycle:
status and speed, against the sweep default and the steady-state default.
bench/model_sweep.py checks the default against the reference integrator itself.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from labrig.analysis.model import Drive, steady_state
from labrig.analysis.model.laws import LAWS
from labrig.analysis.model.sweeps import STEADY_STEPS_PER_CYCLE, STEPS_PER_CYCLE, sweep_chunk
from labrig.robot import load_robot

GRAZING = 1e-4
ROUNDS = 5


def speeds(p, grid: np.ndarray, normal: str, per_cycle: int) -> tuple[np.ndarray, float]:  # noqa: ANN001
    """(speeds m/s, seconds) of the fast engine on the grid, in this thread."""
    began = time.perf_counter()
    out = sweep_chunk(p, grid, 1e-8, 2e-3, 1e-3, normal, per_cycle=per_cycle)[:, 0]
    return out, time.perf_counter() - began


def grid_errors(name: str, normal: str, per_cycles: list[int]) -> None:
    p = load_robot(name).params
    grid = np.arange(10e3, 100e3 + 1.0, 1e3)
    fine, _ = speeds(p, grid, normal, 64)
    check, _ = speeds(p, grid, normal, 48)
    grazing = ~(np.abs(check / fine - 1) <= GRAZING)
    default = STEPS_PER_CYCLE[normal]
    left_out = ", ".join(f"{f / 1e3:g} kHz" for f in grid[grazing]) or "none"
    print(f"{name} ({normal}): {grid.size - grazing.sum()} of {grid.size} points converged (48 and 64 steps agree "
          f"within {GRAZING:g}); grazing, left out: {left_out}")
    for m in per_cycles:
        ratios = []
        for _ in range(ROUNDS):  # paired with the default in each round: the machine's speed drifts between rounds
            v, seconds = speeds(p, grid, normal, m)
            ratios.append(seconds / speeds(p, grid, normal, default)[1])
        rel = np.abs(v / fine - 1)[~grazing]
        kept = grid[~grazing]
        bad = kept[rel > 1e-3]
        print(f"  {m:3d} steps per cycle{' (default)' if m == default else ''}: median {np.median(rel):.2e}, "
              f"90th percentile {np.percentile(rel, 90):.2e}, max {rel.max():.2e} (at {kept[np.argmax(rel)] / 1e3:g} "
              f"kHz); above 1e-3: {', '.join(f'{f / 1e3:g}' for f in bad) or 'none'}; time "
              f"{np.median(ratios):.2f}x the default's (median of {ROUNDS} paired rounds)")


def steady_80(normal: str, per_cycles: list[int]) -> None:
    p = load_robot("60deg").params
    drive = Drive.from_hz(1e-8, 80e3)
    print(f"60deg 80 kHz steady state (100 ms, {normal}); sweep default {STEPS_PER_CYCLE[normal]}, steady-state "
          f"default {STEADY_STEPS_PER_CYCLE[normal]} steps per cycle:")
    for m in per_cycles:
        state = steady_state(p, drive, normal=normal, steps_per_cycle=m)
        tail = f"{state.speed * 1e3:.4f} mm/s, settled at {state.settled_at * 1e3:.3g} ms" if state.status == "steady" \
            else "no speed"
        print(f"  {m:3d} steps per cycle: {state.status}, {tail}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--normal", default="signed", choices=tuple(LAWS))
    parser.add_argument("--per-cycle", type=int, nargs="+", default=[12, 13, 14, 16, 20])
    args = parser.parse_args()
    for name in ("60deg", "45deg"):
        grid_errors(name, args.normal, args.per_cycle)
    steady_80(args.normal, sorted({16, 24, 28, 32, 40, STEADY_STEPS_PER_CYCLE[args.normal]}))


if __name__ == "__main__":
    main()
