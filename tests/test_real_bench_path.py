"""The real-bench code path end to end, without the sim world: a bench file pointing at a 33220A on loopback
(reached through pyvisa-py like a LAN unit) and a `folder` camera fed by a stand-in for vendor software that
saves a recording of the robot each time the operator is asked to record."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bench_files import loopback_bench

from labrig.bench_file import load_bench
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scene import SceneStyle
from labrig.drivers.sim.scpi_server import SCPIServer
from labrig.drivers.sim.synthvideo import steady_poses, write_synthetic_video
from labrig.plan import SweepPlan
from labrig.rig import Rig
from labrig.robot import load_robot
from labrig.sweep import create_session, predictions_table, run_session, tracking_options


class VendorSoftware:
    """Records when asked: the robot walks at a speed set by the generator's real output state."""

    def __init__(self, watch: Path, emulator: Emulator33220A) -> None:
        self.watch = watch
        self.emulator = emulator
        self.truth: list[float] = []

    def __call__(self, prompt: str) -> None:
        snap = self.emulator.snapshot()
        speed = 4.0 + snap.frequency_hz / 1e4 if snap.output_on else 0.0  # mm/s, a made-up robot
        self.truth.append(speed)
        poses = steady_poses(30, 60.0, speed, start_px=(200.0, 180.0))
        with tempfile.TemporaryDirectory() as scratch:
            path = write_synthetic_video(Path(scratch) / "take.avi", poses, 60.0,
                                         SceneStyle(width=640, height=360, noise_sigma=3.0))
            os.replace(path, self.watch / f"take{len(self.truth):03d}.avi")


@pytest.mark.slow
def test_sweep_on_a_loopback_generator_with_a_folder_camera(tmp_path):
    watch = tmp_path / "photron-export"
    watch.mkdir()
    emulator = Emulator33220A(attached_load_ohm=1e6)
    with SCPIServer(emulator) as server:
        config = load_bench(loopback_bench(tmp_path / "bench.toml", server.resource, watch, timeout_s=0.5,
                                           width=640, height=360))
        plan = SweepPlan(start_hz=20e3, stop_hz=40e3, step_hz=10e3, repeats=1, settle_s=0.05, record_s=0.5)
        profile = load_robot("60deg")
        session = create_session(tmp_path / "sessions", "60deg", profile, config, plan, tracking_options(config))
        session.write_predictions(predictions_table(profile, plan))
        vendor = VendorSoftware(watch, emulator)
        run_session(session, bench=Rig(config, operator_message=vendor), command="test")
        assert not emulator.snapshot().output_on
    speeds = pd.read_csv(session.path / "speeds.csv")
    assert session.manifest.status == "complete" and len(speeds) == 3
    assert np.allclose(speeds.sort_values("freq_hz")["speed_mm_s"], vendor.truth, rtol=0.01, atol=0.05)
    assert list(watch.iterdir()) == []  # adopted (moved) into the session
    records = session.steps()
    assert all(r.video.startswith("videos/") and (session.path / r.video).is_file() for r in records)
    assert "folder camera" in session.manifest.instruments["camera"]
    assert all(r.readback_load_ohm == float("inf") and r.readback_vpp == pytest.approx(7.5) for r in records)
