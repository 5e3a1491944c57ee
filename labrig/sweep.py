"""Starting and resuming sweeps: session creation, predictions, the bench, the runner, in that order."""

from __future__ import annotations

import logging
import shutil
from collections import Counter
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import pandas as pd

from labrig.rig import Rig, PlanCheck, check_plan
from labrig.bench_file import BenchConfig, SimConfig
from labrig.errors import SessionError
from labrig.plan import SweepPlan
from labrig.predictions import prediction_table
from labrig.provenance import collect
from labrig.robot import RobotProfile
from labrig.runner import Reposition, RunnerHooks, SweepRunner, Terminated, sigterm_as_exception
from labrig.session.manifest import Invocation, SessionManifest, utc_now
from labrig.session.store import Session

PROTOCOL_LOG = "protocol.log"
#: Disk kept free beyond the estimate, so the OS and other programs are not starved.
DISK_RESERVE_BYTES = 200 * 2**20


@dataclass(frozen=True)
class DryRun:
    """What `--dry-run` reports: the checked plan, its duration and disk use."""

    check: PlanCheck
    n_steps: int
    duration_s: float
    disk_bytes: int
    free_bytes: int


def tracking_options(bench: BenchConfig, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """TrackOptions for the live analysis: the bench's calibration plus any CLI overrides."""
    options: dict[str, Any] = {"px_per_mm": bench.camera.px_per_mm, "forward": bench.camera.forward}
    options.update(extra or {})
    return options


def estimate(bench: BenchConfig, plan: SweepPlan, sessions_dir: Path) -> DryRun:
    """Check the plan against every limit and estimate its wall time and disk use, switching nothing on."""
    check = check_plan(bench, plan)
    cam = bench.camera
    frames = plan.record_s * cam.fps
    bytes_per_frame = {"MJPG": 0.12, "FFV1": 0.6, "raw": 1.0}[cam.codec] * cam.width * cam.height
    per_step_overhead_s = 0.15
    duration = plan.n_steps * (plan.settle_s + plan.record_s + per_step_overhead_s)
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


def predictions_table(profile: RobotProfile, plan: SweepPlan, progress=None) -> pd.DataFrame:
    """The nominal model's speed at the plan's frequencies and on the fine grid over the same range."""
    from labrig.analysis.model import sweep

    amplitude = profile.amplitude_for(plan.volts)
    return prediction_table(lambda freqs: sweep(profile.params, freqs, amplitude, progress=progress) * 1e3,
                            plan.frequencies())


def session_id_for(robot_name: str, now: datetime | None = None) -> str:
    stamp = (now or utc_now()).strftime("%Y%m%dT%H%M%SZ")
    label = Path(robot_name).stem if robot_name.endswith(".toml") else robot_name
    return f"{stamp}_{label}"


def create_session(sessions_dir: Path, robot_name: str, profile: RobotProfile, bench: BenchConfig,
                   plan: SweepPlan, tracking: dict[str, Any]) -> Session:
    now = utc_now()
    manifest = SessionManifest(
        session_id=session_id_for(robot_name, now), created_utc=now, updated_utc=now, robot_name=robot_name,
        robot=profile.model_dump(mode="json"), bench=bench, plan=plan, tracking=tracking,
    )
    return Session.create(sessions_dir, manifest)


def make_bench(manifest: SessionManifest, realtime: bool) -> Rig:
    """The bench of a session; on the sim bench the simulated robot is the session's robot with its gap."""
    sim_robot = None
    if manifest.bench.is_simulated:
        from labrig.simworld.robot import SimRobot

        profile = RobotProfile.model_validate(manifest.robot)
        sim_robot = SimRobot(profile.params, profile.drive_amplitude_per_volt, manifest.bench.sim or SimConfig())
    return Rig(manifest.bench, sim_robot=sim_robot, realtime=realtime)


def run_session(session: Session, *, realtime: bool = False, reposition: Reposition = "auto",
                hooks: RunnerHooks | None = None, command: str | None = None, bench: Rig | None = None) -> Session:
    """Open the session's bench and run every step its journal lacks; the output is off afterwards.

    `bench` (unopened) may be passed to keep a handle on it, e.g. to inspect the simulated instruments.
    """
    with session.exclusive():
        manifest = session.manifest
        check_plan(manifest.bench, manifest.plan)
        manifest.invocations.append(Invocation(command=command or " ".join(sys.argv), started_utc=utc_now(),
                                               provenance=collect()))
        manifest.status = "running"
        manifest.status_detail = None
        session.save_manifest(manifest)
        with protocol_log(session.path / PROTOCOL_LOG), sigterm_as_exception():
            try:
                bench = bench or make_bench(manifest, realtime)
                bench.open()
            except (KeyboardInterrupt, Terminated):  # Rig.open has already switched off and released
                session.set_status("interrupted", "while opening the bench")
                raise
            except BaseException as exc:
                session.set_status("failed", f"could not open the bench: {exc}")
                raise
            try:
                if bench.world is not None:  # the sim robot remembers how often it was driven at each frequency
                    bench.world.seed_visits(Counter(round(r.freq_hz, 3) for r in session.steps()))
                manifest = session.manifest
                manifest.instruments = bench.identities()
                session.save_manifest(manifest)
                SweepRunner(session, bench, manifest.plan, manifest.tracking, reposition=reposition,
                            hooks=hooks).run()
            finally:
                bench.close()
    return session


@contextmanager
def protocol_log(path: Path) -> Iterator[None]:
    """Keep every instrument exchange (drivers, DEBUG), the app's messages (INFO) and Python warnings (such as
    a camera's near-miss settings) in the session's log."""
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    # labrig.drivers propagates into labrig's handler; only its level is raised, so no line is written twice.
    levels = [(logging.getLogger("labrig.drivers"), logging.DEBUG), (logging.getLogger("labrig"), logging.INFO),
              (logging.getLogger("py.warnings"), logging.WARNING)]  # e.g. a camera's near-miss frame rate
    with_handler = [logging.getLogger("labrig"), logging.getLogger("py.warnings")]
    logging.captureWarnings(True)
    previous = [logger.level for logger, _ in levels]
    for logger, level in levels:
        logger.setLevel(level)
    for logger in with_handler:
        logger.addHandler(handler)
    try:
        yield
    finally:
        for logger in with_handler:
            logger.removeHandler(handler)
        for (logger, _), level in zip(levels, previous):
            logger.setLevel(level)
        logging.captureWarnings(False)
        handler.close()


def resumable(session: Session) -> Session:
    """Refuse to resume a session that is complete."""
    manifest = session.manifest
    if manifest.status == "complete":
        raise SessionError(f"session {session.path.name} is already complete",
                           "start a new sweep with labrig run-sweep, or re-analyse it with labrig analyze")
    return session
