"""A realistic synthetic session, built through the Session API, for report and fit tests.

The robot's true speeds come from `labrig.analysis.model.sweep` with a perturbed kappa and a speed gain, and each
repeat scatters around them; each step gets a journal line, a tracked path (CSV) whose slope is the step's
speed, and a tracking summary; the predictions are the nominal profile's. Nothing runs a bench or a camera.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import ParamSpec, TypeVar
from unittest import mock

import numpy as np
import pandas as pd

from labrig.analysis.model import sweep
from labrig.bench_file import load_bench
from labrig.plan import SweepPlan
from labrig.provenance import collect
from labrig.robot import load_robot
from labrig.session.ids import new_session_id
from labrig.session.manifest import Invocation, SessionManifest, StepRecord
from labrig.session.store import Session
from labrig.sweep import predictions_table

FPS = 60.0
PX_PER_MM = 10.0
_ids = itertools.count(1)
P = ParamSpec("P")
R = TypeVar("R")


def _without_fsync(build: Callable[P, R]) -> Callable[P, R]:
    """Skip fsync while building: durability is tested elsewhere, and ~1400 fsyncs make a session slow."""

    @functools.wraps(build)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with mock.patch.object(os, "fsync", lambda fd: None):
            return build(*args, **kwargs)

    return wrapper


@_without_fsync
def make_session(sessions_dir: Path, robot: str = "60deg", *, kappa_factor: float = 0.9, speed_gain: float = 0.9,
                 freq_shift_hz: float = 0.0, scatter_rel: float = 0.05, scatter_abs_mm_s: float = 0.3,
                 repeats: int = 3, start_hz: float = 10e3, stop_hz: float = 100e3, step_hz: float = 1e3,
                 record_s: float = 1.0, lost: tuple[tuple[int, float], ...] = (),
                 warned: tuple[tuple[int, float], ...] = (), record_steps: bool = True, seed: int = 0) -> Session:
    """A complete session of `robot` whose simulated robot has kappa × `kappa_factor`, speed × `speed_gain`
    and its features `freq_shift_hz` higher (as the sim bench's reality gap does).

    `lost` and `warned` name (run, frequency) steps whose tracking lost the dot or raised a warning;
    `record_steps=False` leaves the session as a sweep that was created but never got a step.
    """
    profile = load_robot(robot)
    bench = load_bench("sim")
    plan = SweepPlan(start_hz=start_hz, stop_hz=stop_hz, step_hz=step_hz, repeats=repeats, settle_s=0.5,
                     record_s=record_s)
    created = datetime(2025, 1, 1, tzinfo=UTC) + timedelta(minutes=next(_ids))
    manifest = SessionManifest(
        session_id=new_session_id(profile.name, created), created_utc=created, updated_utc=created, robot_name=robot,
        robot=profile.model_dump(mode="json"), bench=bench, plan=plan,
        tracking={"px_per_mm": PX_PER_MM, "forward": "+x"},
        instruments={"generator": "Agilent Technologies,33220A,SIM00001,2.07-2.06-22-2",
                     "amplifier": "Krohn-Hite 7602M (manual, gain 20 V/V)", "camera": "sim 1280x720 @ 60 fps"},
        invocations=[Invocation(command=f"labrig run-sweep --robot {robot} --bench sim", started_utc=created,
                                provenance=collect())],
    )
    session = Session.create(sessions_dir, manifest)
    session.write_predictions(predictions_table(profile, plan))
    if not record_steps:
        return session

    amplitude = profile.amplitude_for(plan.volts)
    true_params = profile.params.model_copy(update={"kappa": profile.params.kappa * kappa_factor})
    freqs = plan.frequencies()
    true_speeds = sweep(true_params, np.maximum(freqs - freq_shift_hz, 1.0), amplitude) * 1e3 * speed_gain
    true_mm_s = dict(zip(np.round(freqs, 3), true_speeds))
    rng = np.random.default_rng(seed)
    clock = created
    for step in plan.steps():
        mean = float(true_mm_s[round(step.freq_hz, 3)])
        speed = mean * (1 + scatter_rel * rng.standard_normal()) + scatter_abs_mm_s * rng.standard_normal()
        is_lost = (step.run, step.freq_hz) in lost
        track, summary = _tracked_step(speed, record_s, rng, is_lost, (step.run, step.freq_hz) in warned)
        session.write_step_analysis(session.path, step.step_id, track, summary)
        session.append_step(_record(session, step, plan, clock, record_s, bench.amplifier.gain_v_per_v, mean))
        clock += timedelta(seconds=plan.drive_on_per_step_s + 0.2)
    session.rebuild_speeds()
    session.set_status("complete")
    return session


def _tracked_step(speed_mm_s: float, record_s: float, rng: np.random.Generator, lost: bool,
                  warned: bool) -> tuple[pd.DataFrame, dict]:
    """A dot path moving at `speed_mm_s` along +x with a small wobble in y, and its tracking summary."""
    frames = int(round(record_s * FPS))
    t = np.arange(frames) / FPS
    x_mm = 40.0 + speed_mm_s * t + 0.02 * rng.standard_normal(frames)
    y_mm = 36.0 + 0.15 * np.sin(2 * math.pi * 1.3 * t + rng.uniform(0, 6)) + 0.02 * rng.standard_normal(frames)
    found = np.ones(frames, dtype=bool)
    if lost:
        found[frames // 5:] = False
    elif warned:
        found[rng.choice(frames, size=frames // 6, replace=False)] = False
    track = pd.DataFrame({"frame": np.arange(frames), "t_s": t, "x_px": x_mm * PX_PER_MM, "y_px": y_mm * PX_PER_MM,
                          "x_mm": np.where(found, x_mm, np.nan), "y_mm": np.where(found, y_mm, np.nan),
                          "found": found, "quality": np.where(found, 0.9 + 0.05 * rng.random(frames), 0.0)})
    if lost:
        return track, {"speed_mm_s": math.nan, "speed_se_mm_s": math.nan, "paper_speed_mm_s": math.nan,
                       "frames": frames, "frames_found": int(found.sum()), "direction": None,
                       "lost_reason": "dot lost after frame 12 (left the field of view)", "warnings": []}
    slope, _ = np.polyfit(t[found], x_mm[found], 1)
    residual = x_mm[found] - np.polyval(np.polyfit(t[found], x_mm[found], 1), t[found])
    se = float(np.std(residual, ddof=2) / (np.std(t[found]) * math.sqrt(found.sum())))
    direction = "forward" if slope > 0.5 else "backward" if slope < -0.5 else "none"
    return track, {"speed_mm_s": float(slope), "speed_se_mm_s": se, "paper_speed_mm_s": float(slope),
                   "frames": frames, "frames_found": int(found.sum()), "direction": direction, "lost_reason": None,
                   "warnings": ["dot found in 83 % of frames"] if warned else []}


def _record(session: Session, step, plan: SweepPlan, start: datetime, record_s: float, gain: float,  # noqa: ANN001
            true_mm_s: float) -> StepRecord:
    video = session.video_stem(step.step_id).with_suffix(".avi")
    on = start + timedelta(seconds=0.05)
    off = on + timedelta(seconds=plan.drive_on_per_step_s)
    return StepRecord(
        step_id=step.step_id, run=step.run, index=step.index, freq_hz=step.freq_hz, volts=step.volts,
        generator_vpp=2 * step.volts / gain, readback_freq_hz=step.freq_hz, readback_vpp=2 * step.volts / gain,
        readback_load_ohm=math.inf, output_on_utc=on, output_off_utc=off, drive_on_s=plan.drive_on_per_step_s,
        output_off_confirmed=True, video=session.relative(video), video_sha256="0" * 64, video_format="MJPG/avi",
        frames=int(round(record_s * FPS)), fps=FPS, sim_true_speed_mm_s=true_mm_s,
    )
