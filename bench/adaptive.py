"""Adaptive sweep against the paper's 91-step grid on the sim bench: steps used, peak-frequency errors, curve error.

For each robot (60deg, 45deg, and the sim 60deg robot with its kappa raised 3 %, whose forward peak falls between
grid points) this runs the adaptive plan and the 10-100 kHz / 1-kHz grid, both with the same repeats, and
compares their peak estimates (`labrig.analysis.peaks`) with the sim robot's truth: its mean speed (no repeat
scatter) on a 0.05-kHz grid around each peak, taken from the sim world's own robot. The whole-curve error is the
RMS, over a 0.1-kHz grid of the range, of the measured curve (linear between its points) minus that truth.

--engine sim (default) runs real sessions on the sim bench (emulated generator, simulated camera and tracking,
virtual clock), exactly as `labrig run-sweep [--adaptive]` does; --engine direct feeds the sim robot's speed
draws (the same per-visit scatter the sim world films) straight to the planner, without camera or tracking,
which takes seconds instead of minutes. Prints PASS when every adaptive run is within 0.1 kHz of the true forward
peak and 0.3 kHz of the true backward peak with at most 45 frequencies per repeat, else FAIL.

    .venv/bin/python bench/adaptive.py [--engine sim|direct] [--repeats 3] [--budget 45] [--figure PATH]
        [--only ROBOT] [--sweeps grid,adaptive] [--settle 0.5] [--record 1.0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from labrig.adaptive_plan import kappa_guess, rules_by_frequency
from labrig.analysis.adaptive import AdaptiveSettings, coarse_pass, next_round
from labrig.analysis.compare import aggregate_repeats
from labrig.analysis.peaks import PeakSet, find_peaks
from labrig.bench_file import BenchConfig, SimRobotGap, load_bench
from labrig.plan import SweepPlan
from labrig.robot import RobotProfile, load_robot
from labrig.simworld.robot import SimRobot

VOLTS = 75.0
FORWARD_TOL_HZ = 100.0
BACKWARD_TOL_HZ = 300.0
MAX_STEPS = 45


@dataclass(frozen=True)
class Case:
    label: str
    robot: str
    kappa_raise: float


CASES = (Case("60deg", "60deg", 1.0), Case("45deg", "45deg", 1.0), Case("60deg kappa+3%", "60deg", 1.03))


@dataclass
class Outcome:
    freqs_per_repeat: int
    peaks: PeakSet
    curve_freqs: np.ndarray
    curve_mean: np.ndarray
    rules: dict[float, str]
    seconds: float


def bench_for(case: Case, sim_seed: int | None = None) -> BenchConfig:
    """The sim bench, with the robot's kappa raised for the off-grid case (and another scatter seed if given)."""
    bench = load_bench("sim")
    if sim_seed is not None and bench.sim is not None:
        bench = bench.model_copy(update={"sim": bench.sim.model_copy(update={"seed": sim_seed})})
    if case.kappa_raise == 1.0 or bench.sim is None:
        return bench
    gap = bench.sim.robots.get(case.robot) or SimRobotGap()
    base = gap.kappa_factor if gap.kappa_factor is not None else bench.sim.kappa_factor
    robots = {**bench.sim.robots, case.robot: gap.model_copy(update={"kappa_factor": base * case.kappa_raise})}
    return bench.model_copy(update={"sim": bench.sim.model_copy(update={"robots": robots})})


def sim_robot(profile: RobotProfile, bench: BenchConfig) -> SimRobot:
    assert bench.sim is not None
    return SimRobot(profile.params, profile.drive_amplitude_per_volt, bench.sim, profile.name)


def true_peaks(robot: SimRobot) -> tuple[float, float, float]:
    """The robot's forward and backward peak frequencies: the extremes of its mean speed on a 0.05-kHz grid around
    the extremes of a 0.25-kHz scan; and the backward one of that fine scan smoothed by a 0.5-kHz running mean
    (the backward band is rough: its speed jumps by more than the repeat scatter from one 0.05-kHz step to the
    next, so its raw extreme can be a single spike)."""
    coarse = np.arange(10e3, 100e3 + 1, 250.0)
    speeds = np.array([robot.mean_speed_mm_s(f, VOLTS) for f in coarse])
    out = []
    smoothed = float("nan")
    for sign in (1, -1):
        centre = coarse[int(np.argmax(sign * speeds))]
        fine = np.arange(centre - 2e3, centre + 2e3 + 1, 50.0)
        fine_speeds = np.array([robot.mean_speed_mm_s(f, VOLTS) for f in fine])
        out.append(float(fine[int(np.argmax(sign * fine_speeds))]))
        if sign < 0:
            mean = np.convolve(fine_speeds, np.ones(11) / 11, mode="valid")
            smoothed = float(fine[5:-5][int(np.argmin(mean))])
    return out[0], out[1], smoothed


def truth_curve(robot: SimRobot) -> tuple[np.ndarray, np.ndarray]:
    freqs = np.arange(10e3, 100e3 + 1, 100.0)
    return freqs, np.array([robot.mean_speed_mm_s(f, VOLTS) for f in freqs])


def run_direct(profile: RobotProfile, bench: BenchConfig, plan: SweepPlan) -> Outcome:
    """The planner fed with the sim robot's draws: the n-th visit of a frequency has the n-th scatter draw."""
    t0 = time.perf_counter()
    robot = sim_robot(profile, bench)
    visits: dict[float, int] = {}
    rows: list[dict[str, float]] = []

    def measure(freqs: list[float]) -> None:
        for run in range(1, plan.repeats + 1):
            for f in freqs:
                visits[f] = visits.get(f, 0) + 1
                rows.append({"run": run, "freq_hz": f, "speed_mm_s": robot.speed_mm_s(f, VOLTS, visits[f])})

    rules: dict[float, str] = {}
    if plan.adaptive is None:
        freqs = [float(f) for f in plan.frequencies()]
        rules = {f: "grid" for f in freqs}
        measure(freqs)
    else:
        first = coarse_pass(plan.start_hz, plan.stop_hz, plan.step_hz)
        rules = {p.freq_hz: p.rule for p in first}
        measure([p.freq_hz for p in first])
        guess = kappa_guess(profile.params, profile.amplitude_for(VOLTS))
        number = 1
        while True:
            chosen = next_round(plan.adaptive, plan.start_hz, plan.stop_hz, list(rules), aggregate_repeats(
                pd.DataFrame(rows)), number, seed=plan.seed, model=guess)
            if not chosen:
                break
            rules.update({p.freq_hz: p.rule for p in chosen})
            measure([p.freq_hz for p in chosen])
            number += 1
    curve = aggregate_repeats(pd.DataFrame(rows))
    return Outcome(len(rules), find_peaks(curve), curve.freq_hz, curve.mean_mm_s, rules, time.perf_counter() - t0)


def run_sim(profile: RobotProfile, bench: BenchConfig, plan: SweepPlan, sessions: Path) -> Outcome:
    """A real session on the sim bench (virtual clock), as `labrig run-sweep` runs it."""
    from labrig.runner import RunnerHooks
    from labrig.session_run import run_session
    from labrig.sweep import create_session, predictions_table, tracking_options

    t0 = time.perf_counter()
    session = create_session(sessions, profile.name, profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    run_session(session, hooks=RunnerHooks(prompt=None), command="bench/adaptive.py")
    curve = aggregate_repeats(session.speeds())
    rules = rules_by_frequency(session.path, plan)
    return Outcome(len(rules), find_peaks(curve), curve.freq_hz, curve.mean_mm_s, rules, time.perf_counter() - t0)


def curve_rms(outcome: Outcome, truth_f: np.ndarray, truth_v: np.ndarray) -> float:
    keep = np.isfinite(outcome.curve_mean)
    interpolated = np.interp(truth_f, outcome.curve_freqs[keep], outcome.curve_mean[keep])
    return float(np.sqrt(np.mean((interpolated - truth_v) ** 2)))


def error_text(peak_hz: float | None, truth_hz: float) -> str:
    return "none" if peak_hz is None else f"{(peak_hz - truth_hz) / 1e3:+.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("sim", "direct"), default="sim")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--budget", type=int, default=MAX_STEPS)
    parser.add_argument("--coarse-step", type=float, default=4e3)
    parser.add_argument("--min-step", type=float, default=100.0)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0, help="the plans' seed (the planner's ties)")
    parser.add_argument("--sim-seeds", default=None, help="comma-separated scatter seeds of the sim robot, each a "
                        "full run (e.g. 1,2,3,4) [the bench's own, 1]")
    parser.add_argument("--figure", type=Path, default=None, help="write the 60deg kappa+3%% figure (PNG) here")
    parser.add_argument("--only", default=None, help="run only this robot (60deg, 45deg or '60deg kappa+3%%')")
    parser.add_argument("--sweeps", default="grid,adaptive", help="which sweeps to run (grid, adaptive or both)")
    parser.add_argument("--settle", type=float, default=0.5, help="--engine sim: settle time per step, s")
    parser.add_argument("--record", type=float, default=1.0, help="--engine sim: recording time per step, s")
    args = parser.parse_args(argv)
    settings = AdaptiveSettings(budget=args.budget, min_step_hz=args.min_step, batch=args.batch)
    grid_plan = SweepPlan(repeats=args.repeats, settle_s=args.settle, record_s=args.record, volts=VOLTS,
                          seed=args.seed)
    adaptive_plan = grid_plan.model_copy(update={"step_hz": args.coarse_step, "adaptive": settings})
    SweepPlan.model_validate(adaptive_plan.model_dump())  # the coarse pass fits the budget
    print(f"bench/adaptive.py --engine {args.engine}: {args.repeats} repeats at {VOLTS:g} V; adaptive: coarse "
          f"{args.coarse_step / 1e3:g} kHz, budget {args.budget}, min step {args.min_step / 1e3:g} kHz, batch "
          f"{args.batch}; grid: 10-100 kHz in 1-kHz steps (91)")
    print("peak errors are estimate - truth in kHz (truth: the extreme of the sim robot's mean speed on a 0.05-kHz "
          "grid; 'smoothed': of that backward scan after a 0.5-kHz running mean); ± SE: the estimate's standard "
          "error; curve RMS in mm/s")
    header = (f"{'robot':<16} {'sweep':<9} {'freqs/rep':>9} {'fwd true':>9} {'fwd err':>8} {'± SE':>6} "
              f"{'bwd true':>9} {'bwd err':>8} {'± SE':>6} {'smoothed':>9} {'err':>7} {'curve RMS':>10} {'time s':>7}")
    print(header)
    failures = []
    smooth_failures = []
    runs = 0
    figure_data = None
    seeds: list[int | None] = [int(x) for x in args.sim_seeds.split(",")] if args.sim_seeds else [None]
    with tempfile.TemporaryDirectory(prefix="labrig-adaptive-") as scratch:
        for sim_seed, case in ((seed, case) for seed in seeds for case in CASES):
            if args.only is not None and case.label != args.only:
                continue
            if len(seeds) > 1 and case == CASES[0] or args.only and len(seeds) > 1:
                print(f"-- sim robot scatter seed {sim_seed}")
            profile = load_robot(case.robot)
            bench = bench_for(case, sim_seed)
            robot = sim_robot(profile, bench)
            fwd_true, bwd_true, bwd_smooth = true_peaks(robot)
            truth_f, truth_v = truth_curve(robot)
            results = {}
            chosen = [(n, p) for n, p in (("grid", grid_plan), ("adaptive", adaptive_plan)) if n in args.sweeps]
            for name, plan in chosen:
                if args.engine == "sim":
                    outcome = run_sim(profile, bench, plan, Path(scratch) / "sessions")
                else:
                    outcome = run_direct(profile, bench, plan)
                results[name] = outcome
                fwd, bwd = outcome.peaks.forward, outcome.peaks.backward
                print(f"{case.label:<16} {name:<9} {outcome.freqs_per_repeat:>9} {fwd_true / 1e3:>9.3f} "
                      f"{error_text(fwd.freq_hz if fwd else None, fwd_true):>8} "
                      f"{(fwd.freq_se_hz / 1e3 if fwd else float('nan')):>6.3f} {bwd_true / 1e3:>9.3f} "
                      f"{error_text(bwd.freq_hz if bwd else None, bwd_true):>8} "
                      f"{(bwd.freq_se_hz / 1e3 if bwd else float('nan')):>6.3f} {bwd_smooth / 1e3:>9.3f} "
                      f"{error_text(bwd.freq_hz if bwd else None, bwd_smooth):>7} "
                      f"{curve_rms(outcome, truth_f, truth_v):>10.3f} {outcome.seconds:>7.1f}")
                if name == "adaptive":
                    runs += 1
                    forward_ok = (fwd is not None and abs(fwd.freq_hz - fwd_true) <= FORWARD_TOL_HZ
                                  and outcome.freqs_per_repeat <= MAX_STEPS)
                    label = case.label if sim_seed is None else f"{case.label} (seed {sim_seed})"
                    if not (forward_ok and bwd is not None and abs(bwd.freq_hz - bwd_true) <= BACKWARD_TOL_HZ):
                        failures.append(label)
                    if not (forward_ok and bwd is not None and abs(bwd.freq_hz - bwd_smooth) <= BACKWARD_TOL_HZ):
                        smooth_failures.append(label)
                    counts = pd.Series(list(outcome.rules.values())).value_counts().to_dict()
                    print(f"{'':<16} rules: " + ", ".join(f"{rule} {n}" for rule, n in sorted(counts.items())))
            if case.kappa_raise != 1.0 and len(results) == 2:
                figure_data = (case, results, truth_f, truth_v, fwd_true, bwd_true)
    if args.figure is not None and figure_data is not None:
        draw(args.figure, *figure_data)
        print(f"figure: {args.figure}")
    smoothed = "PASS" if not smooth_failures else "FAIL (" + ", ".join(smooth_failures) + ")"
    print(f"against the smoothed backward truth: {runs - len(smooth_failures)} of {runs} adaptive runs within "
          f"±{FORWARD_TOL_HZ / 1e3:g} kHz (forward) and ±{BACKWARD_TOL_HZ / 1e3:g} kHz (backward): {smoothed}")
    verdict = "PASS" if not failures else "FAIL (" + ", ".join(failures) + ")"
    print(f"{runs - len(failures)} of {runs} adaptive runs within ±{FORWARD_TOL_HZ / 1e3:g} kHz (forward) and "
          f"±{BACKWARD_TOL_HZ / 1e3:g} kHz (backward) of the true peaks with at most {MAX_STEPS} frequencies per "
          f"repeat: {verdict}")
    return 0 if not failures else 1


def draw(path: Path, case: Case, results: dict[str, Outcome], truth_f: np.ndarray, truth_v: np.ndarray,
         fwd_true: float, bwd_true: float) -> None:
    """The truth, the grid and the adaptive curve, the adaptive points coloured by the rule that placed them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), gridspec_kw={"width_ratios": [2.2, 1, 1]})
    adaptive = results["adaptive"]
    for ax, (lo, hi) in zip(axes, ((10e3, 100e3), (fwd_true - 1.5e3, fwd_true + 1.5e3),
                                   (bwd_true - 3e3, bwd_true + 3e3)), strict=True):
        ax.plot(truth_f / 1e3, truth_v, color="0.75", lw=1.0, label="sim robot's truth (0.1 kHz)")
        grid = results["grid"]
        ax.plot(grid.curve_freqs / 1e3, grid.curve_mean, "s", ms=3, color="0.35", mfc="none",
                label=f"91-step grid ({grid.freqs_per_repeat} freqs)")
        rule_of = np.array([adaptive.rules.get(round(float(f), 3), "?") for f in adaptive.curve_freqs])
        for rule in sorted(set(rule_of)):
            pick = rule_of == rule
            ax.plot(adaptive.curve_freqs[pick] / 1e3, adaptive.curve_mean[pick], "o", ms=4, label=f"adaptive: {rule}")
        ax.set_xlim(lo / 1e3, hi / 1e3)
        inside = truth_v[(truth_f >= lo) & (truth_f <= hi)]
        pad = 0.08 * (inside.max() - inside.min())
        ax.set_ylim(min(inside.min(), 0) - pad, max(inside.max(), 0) + pad)
        ax.set_xlabel("frequency (kHz)")
        ax.axhline(0, color="0.85", lw=0.6)
    axes[0].set_ylabel("speed (mm/s)")
    axes[0].set_title(f"{case.label}: adaptive ({adaptive.freqs_per_repeat} freqs/repeat) vs grid")
    axes[1].set_title("forward peak")
    axes[2].set_title("backward peak")
    marked = ((axes[1], fwd_true, adaptive.peaks.forward), (axes[2], bwd_true, adaptive.peaks.backward))
    for ax, true_hz, peak in marked:
        ax.axvline(true_hz / 1e3, color="k", lw=0.8, ls=":", label="true peak")
        if peak is not None:
            ax.axvspan((peak.freq_hz - 2 * peak.freq_se_hz) / 1e3, (peak.freq_hz + 2 * peak.freq_se_hz) / 1e3,
                       color="tab:red", alpha=0.25, label="adaptive estimate ±2 SE")
    axes[0].legend(fontsize=7, loc="upper right")
    handles = [h for h, label in zip(*axes[2].get_legend_handles_labels(), strict=True)
               if label in ("true peak", "adaptive estimate ±2 SE")]
    axes[2].legend(handles=handles, fontsize=7, loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
