"""The dry run: every limit checked for the whole plan, and its wall time and disk use estimated."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from labrig.bench_file import BenchConfig
from labrig.errors import SessionError
from labrig.plan import SweepPlan
from labrig.rig import PlanCheck, check_plan

#: Disk kept free beyond the estimate, so the OS and other programs are not starved.
DISK_RESERVE_BYTES = 200 * 2**20
#: Bytes per pixel of one frame for each codec (MJPG and FFV1 measured on the sim scene).
BYTES_PER_PIXEL = {"MJPG": 0.12, "FFV1": 0.6, "raw": 1.0}
PER_STEP_OVERHEAD_S = 0.15


@dataclass(frozen=True)
class DryRun:
    """What `--dry-run` reports: the checked plan, its duration and disk use."""

    check: PlanCheck
    n_steps: int
    duration_s: float
    disk_bytes: int
    free_bytes: int


def estimate(bench: BenchConfig, plan: SweepPlan, sessions_dir: Path) -> DryRun:
    """Check the plan against every limit and estimate its wall time and disk use, switching nothing on."""
    check = check_plan(bench, plan)
    cam = bench.camera
    frames = plan.record_s * cam.fps
    bytes_per_frame = BYTES_PER_PIXEL[cam.codec] * cam.width * cam.height
    duration = plan.n_steps * (plan.settle_s + plan.record_s + PER_STEP_OVERHEAD_S)
    disk = int(plan.n_steps * (frames * bytes_per_frame + frames * 120 + 4096))
    probe = sessions_dir if sessions_dir.exists() else sessions_dir.resolve().parent
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    return DryRun(check=check, n_steps=plan.n_steps, duration_s=duration, disk_bytes=disk, free_bytes=free)


def require_space(dry: DryRun, sessions_dir: Path) -> None:
    if dry.disk_bytes + DISK_RESERVE_BYTES > dry.free_bytes:
        raise SessionError(
            f"the plan needs about {dry.disk_bytes / 2**20:.0f} MiB but only {dry.free_bytes / 2**20:.0f} MiB "
            f"are free under {sessions_dir}",
            "free disk space, pass another --sessions-dir, or shorten the plan (--record, --repeats)")
