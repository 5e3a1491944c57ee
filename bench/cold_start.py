"""Cold start: the first model command of a fresh install, with numba's cache empty, against the same run warm.

Usage: python bench/cold_start.py [--target 15]
Each command runs as a fresh `labrig` process with NUMBA_CACHE_DIR pointed at a new, empty temporary folder
(cold: every kernel it needs is compiled), then again with the folder that run filled (warm: loaded). Commands:
`labrig predict --robot 60deg --start 35k --stop 35k`, and the first step of a sim sweep,
`labrig run-sweep --robot 60deg --bench sim --start 35k --stop 35k --repeats 1 --yes` into a temporary sessions
folder (one step: the whole run is its first step, model predictions and the tracking worker included).
Prints wall and CPU (user + system, the process and its children) seconds, whether the terminal said it was
compiling, and PASS/FAIL of the cold predict against the target (on wall time; on a machine loaded beyond its
cores, on CPU time, as wall time then measures the queue).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NOTICE = "compiling the model's kernels"


def _labrig() -> list[str]:
    script = Path(sys.executable).with_name("labrig")
    return [str(script)] if script.exists() else [shutil.which("labrig") or "labrig"]


def _timed(argv: list[str], cache: Path) -> tuple[float, float, str]:
    """Wall and CPU seconds and the combined output of one run of `argv` with numba's cache in `cache`."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode != 0:
        raise SystemExit(f"FAIL: {' '.join(argv)} exited {done.returncode}:\n{done.stdout}\n{done.stderr}")
    return wall, cpu, done.stdout + done.stderr


def _cold_and_warm(name: str, argv: list[str]) -> tuple[float, float]:
    """Print and return (cold wall, cold CPU) of `argv`; its warm run follows with the cache the cold one filled."""
    with tempfile.TemporaryDirectory(prefix="labrig-numba-cold-") as cache:
        cold_wall, cold_cpu, cold_out = _timed(argv, Path(cache))
        warm_wall, warm_cpu, warm_out = _timed(argv, Path(cache))
    said = "said" if NOTICE in cold_out else "did NOT say"
    quiet = "silent" if NOTICE not in warm_out else "said it compiled AGAIN"
    print(f"{name}: cold {cold_wall:.1f} s wall, {cold_cpu:.1f} s CPU (terminal {said} it was compiling); "
          f"warm {warm_wall:.1f} s wall, {warm_cpu:.1f} s CPU ({quiet}); cold / warm wall {cold_wall / warm_wall:.1f}x")
    return cold_wall, cold_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", type=float, default=15.0, help="cold predict limit, seconds")
    args = parser.parse_args()
    labrig = _labrig()
    cores = len(os.sched_getaffinity(0))
    load = os.getloadavg()[0]
    print(f"machine: {cores} cores, load average {load:.1f} at the start")
    predict = [*labrig, "predict", "--robot", "60deg", "--start", "35k", "--stop", "35k"]
    cold_wall, cold_cpu = _cold_and_warm("labrig predict --robot 60deg --start 35k --stop 35k", predict)
    with tempfile.TemporaryDirectory(prefix="labrig-cold-sessions-") as sessions:
        sweep = [*labrig, "run-sweep", "--robot", "60deg", "--bench", "sim", "--start", "35k", "--stop", "35k",
                 "--repeats", "1", "--yes", "--sessions-dir", sessions]
        _cold_and_warm("first step of a sim run-sweep (35 kHz, 1 repeat)", sweep)
    loaded = max(load, os.getloadavg()[0]) > cores
    measured, basis = (cold_cpu, "CPU (machine loaded beyond its cores)") if loaded else (cold_wall, "wall")
    verdict = "PASS" if measured <= args.target else "FAIL"
    print(f"{verdict}: cold predict {measured:.1f} s {basis}, target <= {args.target:g} s")


if __name__ == "__main__":
    main()
