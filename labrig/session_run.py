"""Running a session: the bench factory and `run_session`, which opens the bench and hands it to the runner."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from labrig.bench_file import BenchConfig, SimConfig
from labrig.events import Declined, EventBus, EventLog
from labrig.protocol_log import PROTOCOL_LOG, protocol_log
from labrig.provenance import collect
from labrig.resume_policy import effective_bench, verified_manifest
from labrig.rig import Rig
from labrig.robot import RobotProfile
from labrig.runner import Reposition, RunnerHooks, SweepRunner, finish, mark_status, reserve_space
from labrig.safety.signals import Terminated, describe, shielded, termination_guard
from labrig.session.manifest import Invocation, SessionManifest, utc_now
from labrig.session.store import Session

if TYPE_CHECKING:
    from labrig.adaptive_plan import AdaptiveSource

#: The event stream of every run of the session, one JSON line per event (no NaN/Infinity).
EVENTS = "events.jsonl"


def make_bench(manifest: SessionManifest, realtime: bool, config: BenchConfig | None = None,
               visa_library: str | None = None) -> Rig:
    """The bench of a session (unopened); on the sim bench the simulated robot is the session's robot with its
    gap. `config` (default: the session's bench) may carry stricter limits than the session; `visa_library`
    is a VISA library given on the command line (never read from a file)."""
    config = config or manifest.bench
    sim_robot = None
    if config.is_simulated:
        from labrig.simworld.robot import SimRobot

        profile = RobotProfile.model_validate(manifest.robot)
        sim_robot = SimRobot(profile.params, profile.drive_amplitude_per_volt, config.sim or SimConfig(),
                             profile.name)
    return Rig(config, sim_robot=sim_robot, realtime=realtime, visa_library=visa_library)


def run_session(session: Session, *, realtime: bool = False, reposition: Reposition = "auto",
                hooks: RunnerHooks | None = None, command: str | None = None, bench: Rig | None = None,
                bus: EventBus | None = None, visa_library: str | None = None,
                confirm: Callable[[EventBus, BenchConfig], None] | None = None) -> Session:
    """Open the session's bench and run every step its journal lacks; the output is off afterwards (or the
    operator has been told, loudly, that it could not be confirmed).

    `bench` (unopened) may be passed to keep a handle on it, e.g. to inspect the simulated instruments; `bus`
    to subscribe displays (progress, live view) to the run's events. `confirm(bus, bench)` is called once the
    bench is open with its output off, before any step (the gain-knob question, asked on the bus so the live
    page can answer it); raising `Declined` ends the run `interrupted` with nothing switched on.
    """
    bus = bus or EventBus(session.path.name)
    hooks = hooks or RunnerHooks()
    with termination_guard(), session.exclusive():
        manifest = verified_manifest(session)
        config = effective_bench(manifest)
        hooks.subscribe_to(bus, manifest.plan)
        bus.subscribe(EventLog(session.path / EVENTS))
        reserve_space(session)
        manifest.invocations.append(Invocation(command=command or " ".join(sys.argv), started_utc=utc_now(),
                                               provenance=collect()))
        manifest.status = "running"
        manifest.status_detail = None
        session.save_manifest(manifest)
        with protocol_log(session.path / PROTOCOL_LOG):
            bench = bench or make_bench(manifest, realtime, config, visa_library)
            _open(session, bench, bus)
            try:
                if confirm is not None:
                    confirm(bus, config)
                bench.surroundings.resume(r.freq_hz for r in session.steps())  # e.g. the sim robot's visits
                manifest = session.manifest
                manifest.instruments = bench.identities()
                session.save_manifest(manifest)
                SweepRunner(session, bench, manifest.plan, manifest.tracking, reposition=reposition,
                            hooks=hooks, bus=bus, source=step_source(session, manifest)).run()
            except Declined as exc:
                with shielded():
                    bench.close()
                    finish(session, bus, bench.safe_state, "interrupted", exc.problem)
                raise
            except BaseException as exc:
                if bus.finished is None:  # failed between opening the bench and the runner's own handling
                    with shielded():
                        bench.close()
                        status = "interrupted" if isinstance(exc, (KeyboardInterrupt, Terminated)) else "failed"
                        how = bus.cancel.reason if bus.cancel.cancelled else describe(exc)  # e.g. live Stop
                        finish(session, bus, bench.safe_state, status, how if status == "interrupted"
                               else f"{type(exc).__name__}: {exc}")
                raise
            finally:
                with shielded():
                    bench.close()
    bus.close()
    return session


def step_source(session: Session, manifest: SessionManifest) -> AdaptiveSource | None:
    """An adaptive plan's planner (with the model-guided rule fitted to the session's robot); None for a grid."""
    if manifest.plan.adaptive is None:
        return None
    from labrig.adaptive_plan import AdaptiveSource, kappa_guess

    profile = RobotProfile.model_validate(manifest.robot)
    guess = kappa_guess(profile.params, profile.amplitude_for(manifest.plan.volts))
    return AdaptiveSource(session.path, manifest.plan, session.rebuild_speeds, model=guess)


def _open(session: Session, bench: Rig, bus: EventBus) -> None:
    """Open the bench; on failure it is already switched off and released, and the session says why."""
    try:
        bench.open()
    except (KeyboardInterrupt, Terminated) as exc:
        with shielded():
            bench.close()
            finish(session, bus, bench.safe_state, "interrupted", f"{describe(exc)} while opening the bench")
        raise
    except BaseException as exc:
        with shielded():
            bench.close()
            finish(session, bus, bench.safe_state, "failed", f"could not open the bench: {exc}")
        raise


__all__ = ["EVENTS", "make_bench", "mark_status", "run_session"]
