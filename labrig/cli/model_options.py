"""Options shared by the model commands (`predict`, `simulate`, `study`) and the heavy commands' `--scheduler`:
one module that both `model_cmds` and `cluster_cmds` import, so neither imports the other."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from labrig.cli.common import console
from labrig.errors import LabrigError
from labrig.executor import SCHEDULER_FILE_HELP, SCHEDULER_HELP

if TYPE_CHECKING:  # numpy and the model load when a command runs, so --help starts fast
    import numpy as np

NORMAL_HELP = "signed (paper: bilateral contact), abs (|N| in friction) or unilateral (the tip may lift off)."


def scheduler_option() -> str:
    return typer.Option("local", "--scheduler", help=SCHEDULER_HELP)


def scheduler_file_option() -> Path | None:
    return typer.Option(None, "--scheduler-file", help=SCHEDULER_FILE_HELP)


def check_normal(value: str) -> str:
    """`value` if it names a contact law of `laws.LAWS` (the one list), else a one-line error listing them."""
    from labrig.analysis.model.laws import LAWS

    if value not in LAWS:
        names = list(LAWS)
        raise LabrigError(f"unknown --normal {value!r}", f"use {', '.join(names[:-1])} or {names[-1]} "
                          "(signed is the paper's law, abs |N| friction, unilateral lets the tip lift off)")
    return value


def frequency_grid(start: float, stop: float, step: float) -> np.ndarray:
    """start, start + step, ... up to stop (Hz); a bad or huge range is a one-line error."""
    from labrig.plan import grid_problem

    if not (start > 0 and stop >= start and step > 0):
        raise LabrigError(f"bad frequency range {start:g}..{stop:g} Hz step {step:g} Hz",
                          "give 0 < --start <= --stop and --step > 0, e.g. --start 10k --stop 100k --step 1k")
    problem = grid_problem(start, stop, step)
    if problem is not None:
        head, _, fix = problem.partition("; ")
        raise LabrigError(head, fix.replace("give a step", "give a --step"))
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    if count > 2_000_000:
        raise LabrigError(f"{count} frequencies is too many", "use a coarser --step or a narrower range")
    import numpy as np

    return start + step * np.arange(count)


#: What the terminal says while numba compiles the model on a fresh install (or after an upgrade).
COMPILE_NOTICE = "compiling the model's kernels (once per install; numba caches them on disk)…"


@contextmanager
def compile_notice() -> Iterator[None]:
    """Within the block, print COMPILE_NOTICE once if the model's kernels are being compiled rather than loaded."""
    from labrig.analysis._jit import on_first_compile

    with on_first_compile(lambda _kernel: console.print(f"[dim]{COMPILE_NOTICE}[/]", highlight=False)):
        yield
