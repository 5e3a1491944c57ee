"""What a session records about itself: the manifest (`session.json`) and journal lines (`steps.jsonl`)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from labrig.bench_file import BenchConfig
from labrig.plan import SweepPlan
from labrig.session import paths

SCHEMA_VERSION = 1
Status = Literal["running", "complete", "interrupted", "failed"]


def utc_now() -> datetime:
    return datetime.now(UTC)


class Provenance(BaseModel):
    """Where and with what the data was taken."""

    labrig_version: str
    git_commit: str | None = None
    git_dirty: bool | None = None
    python: str
    platform: str
    host: str
    user: str | None = None
    packages: dict[str, str] = Field(default_factory=dict)


class Invocation(BaseModel):
    """One process that worked on the session (the first run, then each `labrig resume`)."""

    command: str
    started_utc: datetime
    finished_utc: datetime | None = None
    status: Status = "running"
    detail: str | None = None
    provenance: Provenance


class SessionManifest(BaseModel):
    """`session.json`: everything needed to interpret, resume and report the session."""

    model_config = ConfigDict(extra="forbid")

    schema_version: int = SCHEMA_VERSION
    session_id: str
    created_utc: datetime
    updated_utc: datetime
    status: Status = "running"
    status_detail: str | None = None
    robot_name: str
    robot: dict[str, Any] = Field(description="the robot profile as loaded, overrides applied")
    bench: BenchConfig
    plan: SweepPlan
    tracking: dict[str, Any] = Field(default_factory=dict, description="TrackOptions used by the live analysis")
    instruments: dict[str, str] = Field(default_factory=dict, description="identity of each instrument")
    invocations: list[Invocation] = Field(default_factory=list)
    plan_sha256: str | None = Field(None, description="hash of plan + bench, verified by resume")
    bench_source: str | None = Field(None, description="the bench file (absolute path) or built-in name used")

    @field_validator("session_id")
    @classmethod
    def _plain_id(cls, value: str) -> str:
        if not paths.SESSION_ID.fullmatch(value):
            raise PydanticCustomError(paths.UNSAFE_ERROR, "'{value}' is not a plain folder name", {"value": value})
        return value


class StepRecord(BaseModel):
    """One journal line: a recorded step, written (fsynced) before the next step begins."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="strings")  # no bare NaN/Infinity in the journal

    step_id: str
    run: int
    index: int
    freq_hz: float
    volts: float
    attempt: int = 1
    generator_vpp: float
    readback_freq_hz: float
    readback_vpp: float
    readback_load_ohm: float
    output_on_utc: datetime
    output_off_utc: datetime
    drive_on_s: float
    output_off_confirmed: bool
    video: str = Field(description="path relative to the session folder")
    video_sha256: str
    video_format: str
    frames: int
    fps: float
    sim_true_speed_mm_s: float | None = Field(None, description="sim bench only: the simulated robot's speed")
    repositioned_before: bool = False
    camera_start_on: Literal["time", "sync"] | None = Field(
        None, description="how the recording was started: after the settle time, or on the generator's trigger")

    @field_validator("step_id")
    @classmethod
    def _step_id(cls, value: str) -> str:
        if not paths.STEP_ID.fullmatch(value):
            raise PydanticCustomError(paths.UNSAFE_ERROR, "'{value}' is not a step id such as r01_0010000Hz",
                                      {"value": value})
        return value

    @model_validator(mode="after")
    def _video_of_this_step(self) -> StepRecord:
        """The video is this step's file under videos/: a journal line can name nothing else on disk."""
        match = paths.VIDEO.fullmatch(self.video)
        if match is None or match["step_id"] != self.step_id:
            raise PydanticCustomError(paths.UNSAFE_ERROR, "'{video}' is not a file of step {step} under videos/",
                                      {"video": self.video, "step": self.step_id})
        return self
