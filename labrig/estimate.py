"""The dry run: every limit checked for the whole plan, and its wall time and disk use estimated."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from labrig.bench_file import BenchConfig
from labrig.cameras import bytes_per_frame as camera_bytes_per_frame
from labrig.errors import SessionError
from labrig.plan import SweepPlan
from labrig.rig import PlanCheck, check_plan

#: Disk kept free beyond the estimate, so the OS and other programs are not starved.
DISK_RESERVE_BYTES = 200 * 2**20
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
    bytes_per_frame = camera_bytes_per_frame(cam)  # each camera backend knows its format's size
    duration = plan.n_steps * (plan.settle_s + plan.record_s + PER_STEP_OVERHEAD_S)
    disk = int(plan.n_steps * (frames * bytes_per_frame + frames * 120 + 4096))
    probe = sessions_dir if sessions_dir.exists() else sessions_dir.resolve().parent
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    return DryRun(check=check, n_steps=plan.n_steps, duration_s=duration, disk_bytes=disk, free_bytes=free)


def require_space(dry: DryRun, sessions_dir: Path, what: str = "the plan") -> None:
    """Refuse a plan whose videos and the `DISK_RESERVE_BYTES` kept free do not fit on the disk (both stated)."""
    if dry.disk_bytes + DISK_RESERVE_BYTES > dry.free_bytes:
        raise SessionError(
            f"{what} needs about {dry.disk_bytes / 2**20:.0f} MiB + {DISK_RESERVE_BYTES / 2**20:.0f} MiB kept free "
            f"(reserve) but only {dry.free_bytes / 2**20:.0f} MiB are free under {sessions_dir}",
            "free disk space, pass another --sessions-dir, or shorten the plan (--record, --repeats)")


def for_steps(dry: DryRun, steps: int) -> DryRun:
    """The same estimate for only `steps` of the plan's steps (what a resume still has to record)."""
    share = steps / dry.n_steps if dry.n_steps else 0.0
    return DryRun(check=dry.check, n_steps=steps, duration_s=dry.duration_s * share,
                  disk_bytes=int(dry.disk_bytes * share), free_bytes=dry.free_bytes)
