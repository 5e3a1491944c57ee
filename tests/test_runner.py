"""The sweep runner on the sim bench: end to end, and every way a run can stop, each leaving the output off
and a session that `resume` completes with no step lost or duplicated."""

from __future__ import annotations

import errno
import os
import threading

import numpy as np
import pytest
from runner_helpers import (
    SHORT_PLAN,
    assert_complete_and_consistent,
    at_phase,
    fails_then_resumes,
    new_session,
    output_is_off,
    raise_in,
    run,
    sim_bench,
)

from labrig.drivers.camera.base import CameraError
from labrig.drivers.errors import DriverError
from labrig.runner import DiskFull, RunnerHooks, Terminated
from labrig.session.store import Session
from labrig.worker import AnalysisCrashed


def crash_analyzer(video, options, step_id):
    os._exit(3)  # the worker process dies as a segfaulting library would


def test_end_to_end_short_sweep(tmp_path):
    session = new_session(tmp_path)
    bench = run(session)
    assert output_is_off(bench)
    speeds = assert_complete_and_consistent(session)
    truth = {r.step_id: r.sim_true_speed_mm_s for r in session.steps()}
    measured = speeds.set_index("step_id")["speed_mm_s"]
    errors = np.array([measured[k] - truth[k] for k in truth])
    assert np.all(np.abs(errors) < 0.05 + 0.01 * np.abs(list(truth.values()))), errors
    assert (speeds["frames_found"] == speeds["frames"]).all()
    log = bench.world.emulator.output_log
    assert len(log) >= 2 * SHORT_PLAN.n_steps and log[-1][1] is False
    for record in session.steps():
        assert record.output_off_confirmed and record.readback_load_ohm == float("inf")
        assert record.readback_freq_hz == pytest.approx(record.freq_hz)
        assert record.readback_vpp == pytest.approx(2 * record.volts / 20.0)
    manifest = session.manifest
    assert "33220A" in manifest.instruments["generator"] and manifest.invocations[0].status == "complete"
    protocol = (session.path / "protocol.log").read_text()
    assert "*IDN?" in protocol and "OUTP:LOAD INF" in protocol and protocol.count("OUTP ON") >= SHORT_PLAN.n_steps


@pytest.mark.parametrize("phase", ["configure", "output_on", "settle", "record", "persist", "journaled"])
def test_ctrl_c_in_every_phase_leaves_output_off_and_resumes(tmp_path, phase):
    session = new_session(tmp_path)
    bench = sim_bench(session)
    with pytest.raises(KeyboardInterrupt):
        run(session, RunnerHooks(phase=raise_in(phase, 2, KeyboardInterrupt())), bench=bench)
    assert output_is_off(bench)
    assert session.manifest.status == "interrupted"
    resumed = run(Session.open(session.path))
    assert output_is_off(resumed)
    assert_complete_and_consistent(session)


def test_sigterm_mid_record(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)
    with pytest.raises(Terminated):
        run(session, RunnerHooks(phase=raise_in("record", 3, None)), bench=bench)
    assert output_is_off(bench)
    assert session.manifest.status == "interrupted" and session.manifest.status_detail == "SIGTERM"
    run(session)
    assert_complete_and_consistent(session)


def test_recording_failure(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)

    fail_camera = at_phase("settle", 1, lambda: bench.world.camera.fail_next("sensor readout error"), run_number=1)
    fails_then_resumes(session, bench, fail_camera, CameraError, "sensor readout error")


def test_a_dropped_query_is_survived(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)

    def drop_soon(phase, step):
        if phase == "configure" and step.index == 1:
            bench.world.server.faults.drop_at_command = 4  # the 4th is FREQ? (after OUTP:LOAD?, FREQ, SYST:ERR?)

    run(session, RunnerHooks(phase=drop_soon), bench=bench)
    assert output_is_off(bench) and bench.world.server.connections_accepted >= 2
    assert_complete_and_consistent(session)


def test_link_lost_with_the_output_on(tmp_path):
    """The cable is pulled while the output is on: OUTP OFF cannot be sent by the step, the run fails, and
    safe_off keeps trying until the link is back and the output is confirmed off."""
    session = new_session(tmp_path)
    bench = sim_bench(session)

    def pull_cable():
        server = bench.world.server
        server.faults.refuse = True
        server.drop_connections()
        threading.Timer(0.6, lambda: setattr(server.faults, "refuse", False)).start()
        assert bench.world.emulator.snapshot().output_on

    fails_then_resumes(session, bench, at_phase("record", 1, pull_cable), DriverError)


def test_disk_full_while_journaling(tmp_path, monkeypatch):
    import labrig.session.store as store

    session = new_session(tmp_path)
    real = store.append_line_durable
    calls = {"n": 0}

    def full_disk(path, line):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, line)

    monkeypatch.setattr(store, "append_line_durable", full_disk)
    bench = sim_bench(session)
    with pytest.raises(DiskFull, match="disk .* is full"):
        run(session, bench=bench)
    assert output_is_off(bench)
    assert len(session.steps()) == 2
    monkeypatch.setattr(store, "append_line_durable", real)
    run(session)
    speeds = assert_complete_and_consistent(session)
    assert len(speeds) == SHORT_PLAN.n_steps


def test_analysis_worker_crash_switches_off(tmp_path):
    session = new_session(tmp_path)
    bench = sim_bench(session)
    with pytest.raises(AnalysisCrashed):
        run(session, RunnerHooks(analyzer=crash_analyzer), bench=bench)
    assert output_is_off(bench)
    assert session.manifest.status == "failed"
    run(session)
    assert_complete_and_consistent(session)



def test_robot_is_repositioned_before_it_walks_out_of_view(tmp_path):
    from labrig.bench_file import load_bench
    from labrig.plan import SweepPlan
    from labrig.robot import load_robot
    from labrig.sweep import create_session, predictions_table, tracking_options

    plan = SweepPlan(start_hz=35e3, stop_hz=35e3, repeats=3, settle_s=0.2, record_s=1.5)
    # The bench-wide gap (not the paper-calibrated 60deg robot): the sim robot then walks near the model's
    # prediction, which is what the runner's reposition plans with.
    sim = load_bench("sim")
    config = sim.model_copy(update={"sim": sim.sim.model_copy(update={"robots": {}})})
    profile = load_robot("60deg")
    session = create_session(tmp_path, "60deg", profile, config, plan, tracking_options(config))
    session.write_predictions(predictions_table(profile, plan))
    bench = sim_bench(session)
    prompts = []
    run(session, RunnerHooks(prompt=prompts.append), bench=bench)
    speeds = assert_complete_and_consistent(session)
    assert bench.world.repositions >= 1 and not prompts
    assert (speeds["frames_found"] == speeds["frames"]).all()
    assert (speeds["speed_mm_s"] > 5).all()


def test_drive_on_watchdog_switches_off_a_step_that_overruns(tmp_path):
    import time

    from labrig.bench_file import load_bench
    from labrig.errors import LabrigError
    from labrig.plan import SweepPlan
    from labrig.robot import load_robot
    from labrig.sweep import create_session, tracking_options

    config = load_bench("sim").model_copy(update={"safety": load_bench("sim").safety.model_copy(
        update={"max_drive_on_s": 1.5})})
    plan = SweepPlan(start_hz=30e3, stop_hz=31e3, repeats=1, settle_s=0.1, record_s=0.3)
    session = create_session(tmp_path, "60deg", load_robot("60deg"), config, plan, tracking_options(config))
    bench = sim_bench(session)
    seen = {}

    def stall(phase, step):
        if phase == "record" and step.index == 0:
            time.sleep(1.8)  # a camera that hangs while the drive is on
            seen["on_after_limit"] = bench.world.emulator.snapshot().output_on

    with pytest.raises(LabrigError, match="max_drive_on_s"):
        run(session, RunnerHooks(phase=stall), bench=bench)
    assert seen["on_after_limit"] is False  # switched off by the watchdog, not by the step
    assert output_is_off(bench) and session.manifest.status == "failed" and not session.steps()


def slow_analyzer(video, options, step_id):
    import time

    from labrig.reanalysis import track_video

    time.sleep(1.0)
    return track_video(video, options, step_id)


def test_ctrl_c_while_waiting_for_the_last_analyses(tmp_path):
    import _thread

    session = new_session(tmp_path)
    bench = sim_bench(session)

    def on_step(event):
        if event.done == event.total:
            threading.Timer(0.3, _thread.interrupt_main).start()

    with pytest.raises(KeyboardInterrupt):
        run(session, RunnerHooks(on_step=on_step, analyzer=slow_analyzer), bench=bench)
    assert output_is_off(bench)
    assert session.manifest.status == "interrupted" and len(session.steps()) == SHORT_PLAN.n_steps
    run(session)  # only the analyses are left to do
    assert_complete_and_consistent(session)


def test_one_process_at_a_time(tmp_path):
    from labrig.errors import SessionError

    session = new_session(tmp_path)
    with session.exclusive():
        with pytest.raises(SessionError, match="in use by another labrig process"):
            run(session)
    assert session.manifest.status == "running" and not session.steps()
