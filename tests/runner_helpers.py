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


def at_phase(phase_name: str, index: int, action, run_number: int | None = None):
    """A phase hook that calls `action()` when the runner reaches `phase_name` of step `index` (of `run_number`)."""
    def hook(phase: str, step) -> None:
        if phase == phase_name and step.index == index and run_number in (None, step.run):
            action()
    return hook


def fails_then_resumes(session: Session, bench, hook, error: type[BaseException], match: str | None = None) -> None:
    """The sweep run with `hook` fails with `error` in its second step, output OFF and only the first step
    journaled; a plain resume then completes the session."""
    import pytest

    with pytest.raises(error, match=match):
        run(session, RunnerHooks(phase=hook), bench=bench)
    assert output_is_off(bench)
    assert session.manifest.status == "failed" and len(session.steps()) == 1
    run(session)
    assert_complete_and_consistent(session)


# ---- subprocess helpers: a real `labrig` process, its children, and a generator in another process ----------
def labrig_cmd(*args: str) -> list[str]:
    import sys

    return [sys.executable, "-c", "from labrig.cli.main import main; main()", *args]


def journal_lines(sessions: Path) -> int:
    journals = list(sessions.glob("*/steps.jsonl"))
    if not journals:
        return 0
    return sum(1 for line in journals[0].read_text().splitlines() if line.strip())


def children_of(pid: int) -> list[int]:
    """Pids whose parent is `pid` (the analysis worker, the multiprocessing resource tracker)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_until(condition, timeout_s: float, what: str, proc=None) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended while waiting for {what}: "
                                 f"{(proc.stderr.read() if proc.stderr else b'').decode()[-2000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


EMULATOR_SCRIPT = """
import sys, time
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import SCPIServer
emulator = Emulator33220A(attached_load_ohm=1e6)
with SCPIServer(emulator) as server:
    print(server.resource, flush=True)
    while True:
        snap = emulator.snapshot()
        with open(sys.argv[1], "w") as out:
            out.write("on" if snap.output_on else "off")
        time.sleep(0.02)
"""


class GeneratorProcess:
    """A 33220A emulator served on loopback by another process, as a LAN generator is: it survives labrig,
    can be frozen (SIGSTOP: an unresponsive generator) and reports its output state in a file."""

    def __init__(self, folder: Path) -> None:
        import subprocess
        import sys

        self.state_file = folder / "generator-output.txt"
        self.proc = subprocess.Popen([sys.executable, "-c", EMULATOR_SCRIPT, str(self.state_file)],
                                     stdout=subprocess.PIPE, text=True)
        self.resource = self.proc.stdout.readline().strip()

    def output_on(self) -> bool:
        """The emulator's output state (a read caught while the file is being rewritten, or before its first
        write, is read again)."""
        while True:
            try:
                state = self.state_file.read_text()
            except FileNotFoundError:
                state = ""
            if state:
                return state == "on"
            time.sleep(0.005)

    def freeze(self) -> None:
        os.kill(self.proc.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        self.thaw()
        self.proc.kill()
        self.proc.wait(10)
