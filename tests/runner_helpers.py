"""Helpers for the sweep-runner tests: a short plan on the sim bench, and session consistency checks."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pandas as pd

from labrig.bench_file import load_bench
from labrig.plan import SweepPlan
from labrig.robot import load_robot
from labrig.runner import RunnerHooks
from labrig.session.store import Session
from labrig.sweep import create_session, make_bench, predictions_table, run_session, tracking_options

SHORT_PLAN = SweepPlan(start_hz=30e3, stop_hz=40e3, step_hz=5e3, repeats=2, settle_s=0.2, record_s=0.5)


def new_session(tmp_path: Path, plan: SweepPlan = SHORT_PLAN, robot: str = "60deg") -> Session:
    profile = load_robot(robot)
    bench = load_bench("sim")
    session = create_session(tmp_path, robot, profile, bench, plan, tracking_options(bench))
    session.write_predictions(predictions_table(profile, plan))
    return session


def sim_bench(session: Session, realtime: bool = False):
    """An unopened sim bench for the session, kept by the test so its emulator can be inspected afterwards."""
    return make_bench(session.manifest, realtime)


def run(session: Session, hooks: RunnerHooks | None = None, bench=None):
    """Run the session on a (fresh) sim bench; returns the closed bench so its emulator can be inspected."""
    bench = bench or sim_bench(session)
    try:
        run_session(session, hooks=hooks, bench=bench, command="test")
    finally:
        bench.close()
    return bench


def assert_complete_and_consistent(session: Session) -> pd.DataFrame:
    """Every planned step journaled exactly once, analysed once, nothing extra; returns speeds.csv."""
    planned = [s.step_id for s in session.manifest.plan.steps()]
    lines = [line for line in session.journal_path.read_text().splitlines() if line.strip()]
    journaled = [r.step_id for r in session.steps()]
    assert sorted(journaled) == sorted(planned)
    assert len({line for line in lines}) >= len(planned)
    speeds = pd.read_csv(session.path / "speeds.csv")
    assert sorted(speeds["step_id"]) == sorted(planned)
    assert speeds["predicted_speed_mm_s"].notna().all()
    for record in session.steps():
        assert (session.path / record.video).exists()
    assert session.manifest.status == "complete"
    return speeds


def output_is_off(bench) -> bool:
    return not bench.world.emulator.snapshot().output_on


def raise_in(phase_name: str, at_step: int, exc: BaseException):
    """A phase hook that raises `exc` (None: sends SIGTERM) in `phase_name` of this process's `at_step`-th step."""
    seen = {"n": 0}

    def hook(phase: str, step) -> None:
        if phase == "configure":
            seen["n"] += 1
        if phase == phase_name and seen["n"] == at_step:
            if exc is None:  # a real SIGTERM; its handler raises inside the sleep
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
                raise AssertionError("SIGTERM was not turned into an exception")
            raise exc

    return hook
