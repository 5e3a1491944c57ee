"""Scale-out on Dask: a fixed study and an archive re-analysis on 1 and on 2 LocalCluster worker processes.

Usage: python bench/study.py [--sets 48] [--chunk 2] [--sessions 4] [--repeats 3]
Prints, for each job, the in-process time (baseline, same run), the time on a 1-worker and on a 2-worker
LocalCluster (processes, loopback), the 2-worker speed-up over 1 worker (goal >= 1.8x on 2 free cores), the
scheduling overhead per task (the round trip of an empty task) and the 1-worker minus in-process time per task.
The CPU cores the workers obtained (their CPU seconds / wall time) say how much of the machine they got.
Times are the best of --repeats interleaved rounds (workers are warmed up first: compiled kernels and imports
are not timed); the speed-up is also given as the median over rounds of each round's own 1-worker / 2-worker
ratio, which a drifting machine speed (a shared VM's) disturbs less than a ratio of bests taken at other moments.
Only the cluster being timed is alive (an idle cluster's housekeeping would take CPU from it), and the clusters
are the ones `--scheduler local:N` starts (`labrig.executor.local_cluster_client`).
The machine's load average is printed: on a machine loaded beyond its cores the speed-up measures the queue.
The machine's own ceiling is measured in the same run: a fixed pure-Python CPU loop run alone and then twice at
once in two processes (no Dask); on a shared virtual machine two busy vCPUs may deliver less than twice one, and
no scheduler can beat that ratio.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from labrig.analysis.model.sweeps import default_processes


def _warm() -> int:
    """Import and compile what the tasks use, on a worker (not timed)."""
    from labrig.analysis.model import sweep_details
    from labrig.analysis.tracking import DotTracker
    from labrig.robot import load_robot

    profile = load_robot("60deg")
    sweep_details(profile.params, [30e3, 40e3], profile.amplitude_for(75.0), processes=1)
    tracker = DotTracker()  # the tracker's compiled kernels load from numba's cache on their first call
    yy, xx = np.mgrid[:96, :128]
    for shift in range(4):
        tracker.update(np.where((xx - 60 - shift) ** 2 + (yy - 48) ** 2 < 36, 220, 30).astype(np.uint8))
    return os.getpid()


def _timed(run: Callable[[], None], client=None) -> tuple[float, float]:  # noqa: ANN001
    """Wall time of one run, and the CPU cores the workers got during it (their CPU seconds / wall)."""
    cpu = sum(client.run(time.process_time).values()) if client is not None else 0.0
    began = time.perf_counter()
    run()
    wall = time.perf_counter() - began
    cores = (sum(client.run(time.process_time).values()) - cpu) / wall if client is not None else math.nan
    return wall, cores


@contextmanager
def _cluster(workers: int) -> Iterator[object]:
    """None for the in-process baseline, else a warmed-up client of a fresh `workers`-process LocalCluster."""
    if not workers:
        yield None
        return
    from labrig.executor import local_cluster_client

    with local_cluster_client(workers) as client:
        client.run(_warm)
        yield client


def _spin(n: int = 4_000_000) -> float:
    """Wall seconds of a fixed CPU-bound loop (the ceiling's unit of work)."""
    began = time.perf_counter()
    total = 0
    for i in range(n):
        total += i * i % 7
    return time.perf_counter() - began


def machine_ceiling(rounds: int) -> float:
    """Median over `rounds` of the throughput of two processes at once over one alone, on a fixed CPU loop."""
    from concurrent.futures import ProcessPoolExecutor

    from labrig.executor import spawn_pool

    pool: ProcessPoolExecutor = spawn_pool(2)  # type: ignore[assignment]
    with pool:
        pool.submit(_spin, 10).result()
        ratios = []
        for _ in range(rounds):
            alone = pool.submit(_spin).result()
            both = max(f.result() for f in [pool.submit(_spin), pool.submit(_spin)])
            ratios.append(2 * alone / both)
    return float(np.median(ratios))


def _empty() -> None:
    return None


def _round_trip(client, n: int = 200) -> float:  # noqa: ANN001
    executor = client.get_executor(pure=False)
    began = time.perf_counter()
    for future in [executor.submit(_empty) for _ in range(n)]:
        future.result()
    return (time.perf_counter() - began) / n


def _report(label: str, tasks: int, serial: float, times: dict[int, tuple[float, float]], trip: float,
            ceiling: float) -> None:
    speedup = times[1][0] / times[2][0]
    print(f"{label}: {tasks} tasks")
    print(f"  in this process (baseline): {serial:7.2f} s")
    for workers, (t, cores) in times.items():
        print(f"  LocalCluster, {workers} worker{'s' if workers > 1 else ''}:  {t:7.2f} s   "
              f"({serial / t:.2f}x the in-process speed; the workers got {cores:.2f} CPU cores)")
    print(f"  speed-up 2 workers over 1: {speedup:.2f}x (goal >= 1.8x on 2 free cores: "
          f"{'met' if speedup >= 1.8 else 'not met here'}); CPU cores obtained 2 over 1: "
          f"{times[2][1] / times[1][1]:.2f}x; {speedup / ceiling:.0%} of this machine's own 2-process ceiling "
          f"({ceiling:.2f}x)")
    print(f"  scheduling overhead per task: {trip * 1e3:.2f} ms (round trip of an empty task, 2 workers); "
          f"1-worker time minus in-process time: {(times[1][0] - serial) / tasks * 1e3:+.1f} ms per task "
          "(includes load noise)")


def _study(args, tmp: Path) -> tuple[int, Callable]:  # noqa: ANN001
    from labrig.study import StudySpec, Vary, run_study

    kappas = list(np.linspace(20.0, 30.0, args.sets // 2))
    spec = StudySpec(robot="60deg", vary=[Vary(name="kappa", values=kappas), Vary(name="mu_k", values=[0.28, 0.34])],
                     freq_hz=list(np.arange(10e3, 100.5e3, 1e3)), volts=75.0, chunk=args.chunk)
    count = iter(range(10**6))

    def run(executor) -> None:  # noqa: ANN001
        out = tmp / f"study-{next(count)}.csv"
        run_study(spec, out, executor)
        shutil.rmtree(out.with_name(out.name + ".parts"))
    return -(-len(spec.grid()) // spec.sets_per_chunk), run


def _archive(args, tmp: Path) -> tuple[int, Callable]:  # noqa: ANN001
    from labrig.archive import prepare, run_archive
    from labrig.cli.main import run as cli
    from labrig.session.store import Session

    root = tmp / "sessions"
    for seed in range(args.sessions):
        code = cli(["run-sweep", "--robot", "60deg", "--sessions-dir", str(root), "--yes", "--seed", str(seed),
                    "--start", "30k", "--stop", "45k", "--step", "5k", "--repeats", "1", "--settle", "0.1s",
                    "--record", "1s"])
        assert code == 0, "could not record the sim sessions"
    sessions = [Session.open(p) for p in sorted(root.iterdir())]
    count = iter(range(10**6))

    def run(executor) -> None:  # noqa: ANN001
        name = f"bench-{next(count)}"
        run_archive([prepare(s, dict(s.manifest.tracking), name) for s in sessions], executor)
    return sum(len(s.steps()) for s in sessions), run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=48, help="parameter sets of the study (kappa × 2 mu_k)")
    parser.add_argument("--chunk", type=int, default=2, help="parameter sets per task")
    parser.add_argument("--sessions", type=int, default=4, help="sim sessions of 4 one-second videos")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.core"):
        logging.getLogger(name).setLevel(logging.ERROR)  # the clusters' shutdown chatter (slow exits under load)
    load = os.getloadavg()[0]
    cores = default_processes()
    print(f"machine: {cores} cores, load average {load:.1f}"
          + (" — loaded beyond its cores: speed-ups below are not those of free cores" if load > cores else ""))
    _warm()
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        jobs = [("study (model sweeps, 91 frequencies per set)", *_study(args, tmp)),
                ("archive re-analysis (one task per video)", *_archive(args, tmp))]
        best: dict[str, dict[int, tuple[float, float]]] = {label: {} for label, _, _ in jobs}
        walls: dict[str, dict[int, list[float]]] = {label: {1: [], 2: []} for label, _, _ in jobs}
        trip = math.nan
        for _ in range(args.repeats):  # interleaved, so a change of load hits every configuration alike
            for workers in (0, 1, 2):
                with _cluster(workers) as client:
                    if workers == 2 and not math.isfinite(trip):
                        trip = _round_trip(client)
                    for label, _, run in jobs:
                        executor = client.get_executor(pure=False) if client is not None else None
                        result = _timed(lambda run=run, e=executor: run(e), client)
                        if workers:
                            walls[label][workers].append(result[0])
                        if workers not in best[label] or result[0] < best[label][workers][0]:
                            best[label][workers] = result
        serial = {label: best[label].pop(0)[0] for label in best}
        times = best
        ceiling = machine_ceiling(2 * args.repeats)
        print(f"machine ceiling: two processes at once deliver {ceiling:.2f}x one alone (median of {2 * args.repeats}, "
              "a fixed CPU loop, no Dask)")
        for label, tasks, _ in jobs:
            _report(label, tasks, serial[label], times[label], trip, ceiling)
            ratios = sorted(a / b for a, b in zip(walls[label][1], walls[label][2]))
            print(f"  per round (1-worker and 2-worker runs a few seconds apart): 2 over 1 median "
                  f"{float(np.median(ratios)):.2f}x, range {ratios[0]:.2f}–{ratios[-1]:.2f}x over {len(ratios)} rounds "
                  "(on a machine whose speed drifts, the figure to trust)")


if __name__ == "__main__":
    main()
