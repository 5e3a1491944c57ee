"""Start-up time of the `labrig` command: `--version`, `--help` and every command's `--help`, as wall time.

Usage: python bench/cli_startup.py [--repeats 5]
Each invocation is a fresh process (the console script of this environment). Prints the median and the
spread (min–max) of wall and CPU time over the repeats, the baseline of a bare `python -c pass` measured in
the same run, and PASS/FAIL against the targets: --version and --help <= 0.3 s, any command's --help <= 0.5 s
(on wall time; on a machine loaded beyond its cores, on CPU time, as wall time then measures the queue).
It also lists any heavy library (cv2, numba, pandas, matplotlib, scipy) that `--help` or importing the
session store loads; there should be none.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("cv2", "numba", "pandas", "matplotlib", "scipy")
TARGETS = {("--version",): 0.3, ("--help",): 0.3}
COMMAND_TARGET_S = 0.5


def _labrig() -> list[str]:
    script = Path(sys.executable).with_name("labrig")
    return [str(script)] if script.exists() else [shutil.which("labrig") or "labrig"]


def _wall(argv: list[str], repeats: int) -> tuple[list[float], list[float]]:
    """Wall and CPU (user + system) seconds of each of `repeats` fresh runs of `argv`."""
    walls, cpus = [], []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return walls, cpus


def _commands() -> list[tuple[str, ...]]:
    import typer

    from labrig.cli.main import _register, app

    _register()
    found = []

    def walk(group, prefix: tuple[str, ...]) -> None:  # noqa: ANN001
        for name, command in group.commands.items():
            if hasattr(command, "commands"):
                walk(command, prefix + (name,))
            else:
                found.append(prefix + (name,))

    walk(typer.main.get_command(app), ())
    return found


def _heavy_after(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=False).stdout
    return [m for m in out.strip().split(",") if m]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0]
    loaded = load > cores
    baseline, baseline_cpu = _wall([sys.executable, "-c", "pass"], args.repeats)
    print(f"machine: load average {load:.1f} on {cores} cores"
          + (" — LOADED: each verdict is on CPU time (what the command costs; wall time here mostly waits "
             "for a core); rerun on an idle machine for wall-time verdicts" if loaded else ": verdicts on wall time"))
    print(f"baseline python -c pass: median wall {statistics.median(baseline):.3f} s, "
          f"CPU {statistics.median(baseline_cpu):.3f} s over {args.repeats} runs")
    cases = [(("--version",), TARGETS[("--version",)]), (("--help",), TARGETS[("--help",)])]
    cases += [(command + ("--help",), COMMAND_TARGET_S) for command in _commands()]
    failed = 0
    for argv, target in cases:
        walls, cpus = _wall(_labrig() + list(argv), args.repeats)
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        verdict = "PASS" if (cpu if loaded else wall) <= target else "FAIL"
        failed += verdict == "FAIL"
        print(f"labrig {' '.join(argv):<24} wall median {wall:.3f} s (min–max {min(walls):.3f}–{max(walls):.3f}), "
              f"CPU median {cpu:.3f} s, target <= {target:.1f} s: {verdict}")
    for what, code in (("labrig --help (its modules)", "from labrig.cli.main import _register\n_register()"),
                       ("import labrig.session.store", "import labrig.session.store")):
        heavy = _heavy_after(code)
        failed += bool(heavy)
        print(f"{what}: loads {', '.join(heavy) if heavy else 'none of ' + ', '.join(HEAVY)}: "
              f"{'FAIL' if heavy else 'PASS'}")
    print("all PASS" if not failed else f"{failed} FAIL")


if __name__ == "__main__":
    main()
