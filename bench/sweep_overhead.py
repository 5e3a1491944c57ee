"""Runner overhead on a real-time sim sweep: wall time per step against its settle + record time.

Usage: python bench/sweep_overhead.py [--steps 12] [--settle 0.5] [--record 1.0] [--live [--pairs 2]]
Prints per-step wall time, the baseline (settle + record, measured in the same run as the sum of the planned
times) and the overhead as a percentage; the target is at most 5 % per step. With --live, sweeps without and
with the live view (served, and followed by a page client) alternate `--pairs` times and the difference of the
median overheads is printed (target at most 1 percentage point).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from labrig.bench_file import load_bench
from labrig.events import EventBus
from labrig.integrity import DamagedRecording
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.runner import RunnerHooks
from labrig.sweep import create_session, make_bench, predictions_table, run_session, tracking_options


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=12)
    parser.add_argument("--settle", type=float, default=0.5)
    parser.add_argument("--record", type=float, default=1.0)
    parser.add_argument("--live", action="store_true", help="compare sweeps without and with the live view")
    parser.add_argument("--pairs", type=int, default=2, help="--live: alternating without/with pairs")
    args = parser.parse_args()
    if args.live:
        compare_live(args)
    else:
        measure(args)


def measure(args: argparse.Namespace, live: bool = False) -> float:
    """One real-time sim sweep; prints its figures and returns the median per-step overhead in percent."""
    plan = SweepPlan(start_hz=30e3, stop_hz=30e3 + (args.steps - 1) * 1e3, step_hz=1e3, repeats=1,
                     settle_s=args.settle, record_s=args.record)
    profile = load_robot("60deg")
    bench_config = load_bench("sim")
    stamps: list[float] = []
    phases: list[tuple[str, float]] = []

    def phase(name: str, step) -> None:
        now = time.perf_counter()
        phases.append((name, now))
        if name == "configure":
            stamps.append(now)

    with tempfile.TemporaryDirectory() as tmp:
        session = create_session(Path(tmp), "60deg", profile, bench_config, plan, tracking_options(bench_config))
        session.write_predictions(predictions_table(profile, plan))
        bench = make_bench(session.manifest, realtime=True)
        started, cpu_started = time.perf_counter(), time.process_time()
        bus = EventBus(session.path.name)
        with live_view(session, bus, live):
            run_session(session, hooks=RunnerHooks(phase=phase), bench=bench, command="bench/sweep_overhead.py",
                        bus=bus)
        total, cpu = time.perf_counter() - started, time.process_time() - cpu_started
        steps_done = len(session.steps())

    per_step = [b - a for a, b in zip(stamps, stamps[1:])]
    spans: dict[str, list[float]] = {}
    for (name, t0), (_, t1) in zip(phases, phases[1:]):
        spans.setdefault(name, []).append(t1 - t0)
    print("median time from each phase to the next: " + ", ".join(
        f"{name} {1e3 * statistics.median(values):.0f} ms" for name, values in spans.items()))
    baseline = args.settle + args.record
    median = statistics.median(per_step)
    worst = max(per_step)
    print(f"steps: {steps_done}, settle {args.settle:g} s + record {args.record:g} s = baseline {baseline:.3f} s/step")
    print("per step (s): " + " ".join(f"{value:.3f}" for value in per_step))
    print(f"wall per step (configure→configure): median {median:.3f} s, max {worst:.3f} s")
    print(f"overhead per step: median {100 * (median / baseline - 1):.2f} %, worst {100 * (worst / baseline - 1):.2f} %"
          f" (target <= 5 %)")
    print(f"whole run incl. bench open, predictions drain and close: {total:.2f} s for "
          f"{steps_done * baseline:.2f} s of planned drive time ({100 * (total / (steps_done * baseline) - 1):.1f} %)")
    print(f"CPU time of this process (runner, sim bench{', live view' if live else ''}; not the analysis worker): "
          f"{cpu / steps_done * 1e3:.0f} ms per step")
    return 100 * (median / baseline - 1)


@contextmanager
def live_view(session, bus: EventBus, live: bool):
    """With `live`, the live view served on the run's bus and a page following it."""
    if not live:
        yield
        return
    from live_page import PageClient

    from labrig.live.link import reserve, serve_run

    sock = reserve(True, "127.0.0.1", 0)
    url = f"http://127.0.0.1:{sock.getsockname()[1]}/"
    with PageClient(url) as page, serve_run(session, bus, sock, lambda line: None):
        yield  # the page connects to the bound socket and reads until the server stops
    print(f"live view: the page (its own process) received {page.report}")


def compare_live(args: argparse.Namespace) -> None:
    """Alternate sweeps without and with the live view; print each median overhead and their difference."""
    without, with_live = [], []
    for pair in range(args.pairs):
        try:
            print(f"--- pair {pair + 1}: without the live view")
            plain = measure(args)
            print(f"--- pair {pair + 1}: with the live view (served, one page following the event stream)")
            with_live.append(measure(args, live=True))
            without.append(plain)
        except DamagedRecording as exc:  # a machine too loaded to render the sim camera in real time
            print(f"pair {pair + 1} not counted: {exc.problem}")
    if not without:
        print("FAIL: no pair completed (the sim camera could not keep up with real time on this machine)")
        return
    difference = statistics.median(with_live) - statistics.median(without)
    print(f"median per-step overhead without --live: {statistics.median(without):.2f} % "
          f"({', '.join(f'{v:.2f}' for v in without)}), with --live: {statistics.median(with_live):.2f} % "
          f"({', '.join(f'{v:.2f}' for v in with_live)})")
    verdict = "ok" if difference <= 1.0 and statistics.median(with_live) <= 5.0 else "FAIL"
    print(f"difference: {difference:+.2f} percentage points (target <= 1; overhead with --live <= 5 %): {verdict}")


if __name__ == "__main__":
    main()
