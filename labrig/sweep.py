"""Starting sweeps: the session id, the new session's manifest and tracking options.

The other jobs of a sweep live in their own modules (re-exported here for callers of the old names):
`labrig.estimate` (dry run), `labrig.predictions` (model table), `labrig.session_run` (bench factory and
`run_session`), `labrig.protocol_log`, `labrig.resume_policy` (what resume checks).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from labrig.bench_file import BenchConfig
from labrig.estimate import DISK_RESERVE_BYTES, DryRun, estimate, require_space
from labrig.integrity import plan_hash
from labrig.plan import SweepPlan
from labrig.predictions import predictions_table
from labrig.protocol_log import PROTOCOL_LOG, protocol_log
from labrig.resume_policy import resumable
from labrig.robot import RobotProfile
from labrig.session.ids import new_session_id
from labrig.session.manifest import SessionManifest, utc_now
from labrig.session.store import Session
from labrig.session_run import make_bench, run_session


def tracking_options(bench: BenchConfig, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """TrackOptions for the live analysis: the bench's calibration (and expected dot position) plus CLI overrides."""
    options: dict[str, Any] = {"px_per_mm": bench.camera.px_per_mm, "forward": bench.camera.forward}
    if bench.camera.expected_dot_px is not None:
        options["expected_dot_px"] = list(bench.camera.expected_dot_px)
    options.update(extra or {})
    return options


def create_session(sessions_dir: Path, robot_name: str, profile: RobotProfile, bench: BenchConfig,
                   plan: SweepPlan, tracking: dict[str, Any], bench_source: str | None = None) -> Session:
    """A new session folder whose manifest carries the hash of its plan and bench (verified on resume) and
    where the bench came from (re-read on resume for stricter limits)."""
    now = utc_now()
    manifest = SessionManifest(
        session_id=new_session_id(profile.name, now), created_utc=now, updated_utc=now, robot_name=robot_name,
        robot=profile.model_dump(mode="json"), bench=bench, plan=plan, tracking=tracking,
        plan_sha256=plan_hash(plan, bench), bench_source=bench_source,
    )
    return Session.create(sessions_dir, manifest)


__all__ = ["DISK_RESERVE_BYTES", "DryRun", "PROTOCOL_LOG", "create_session", "estimate",
           "make_bench", "predictions_table", "protocol_log", "require_space", "resumable", "run_session",
           "tracking_options"]
