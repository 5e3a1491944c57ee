"""What the caller can choose about tracking one video: calibration, axis, seed, method and hints."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from labrig.analysis.calibration import Calibration

AXIS_NAMES = ("+x", "-x", "+y", "-y", "auto")


class TrackOptions(BaseModel):
    """Options of `analyze_video`; the defaults suit the synthetic scene and a 60 fps 1280x720 camera.

    Angles and axes are in image coordinates (x right, y down; +90 degrees points down the image), or in the
    calibration's floor coordinates when a homography `calibration` is given.
    """

    model_config = ConfigDict(extra="forbid")

    px_per_mm: float | None = Field(None, gt=0, description="image scale; None leaves the mm columns empty")
    px_per_mm_rel_se: float = Field(0.0, ge=0, lt=0.5, description="relative standard uncertainty of px_per_mm")
    calibration: Calibration | None = Field(None, description="a fitted calibration; replaces px_per_mm")
    camera_height_mm: float | None = Field(None, gt=0, description="lens above the floor, for the parallax fix")
    dot_height_mm: float = Field(0.0, ge=0, description="dot above the floor the calibration was made on")
    fps: float | None = Field(None, gt=0, description="override the file's frame rate and timestamps")
    forward: str | float = Field("+x", description="+x, -x, +y, -y, an angle in degrees, or auto")
    seed: tuple[float, float] | None = Field(None, description="(x, y) px near the dot in the first frame")
    expected_dot_px: tuple[float, float] | None = Field(
        None, description="the bench's expected dot position (x, y) px: of two plausible dots at the start, the "
                          "one nearest it is taken (a warning says so); unlike seed it never narrows the search")
    roi: tuple[int, int, int, int] | None = Field(None, description="(x, y, w, h) px to search the dot in")
    method: Literal["centroid", "template"] = "centroid"
    window: tuple[float, float] | None = Field(None, description="(t0, t1) s over which speed is fitted")
    polarity: Literal["bright", "dark"] = "bright"
    dot_radius_px: float | None = Field(None, gt=0.5, description="expected dot radius; None finds it")
    min_dot_radius_px: float = Field(4.0, gt=0.5, description="smallest dot the automatic search accepts")
    max_dot_radius_px: float = Field(25.0, gt=1, description="largest dot the automatic search accepts")
    search_px: int | None = Field(None, ge=8, description="side of the search window; None sizes it from the dot")
    low_fraction: float = Field(0.15, gt=0, lt=0.5, description="weights start this far above the background")
    min_quality: float = Field(0.4, ge=0, le=1, description="frames below this quality are marked lost")
    stationary_mm_s: float = Field(0.0, ge=0, description="the bench's speed resolution: |speed| below this "
                                   "(or below 3 SE) counts as stationary")

    @field_validator("forward", mode="before")
    @classmethod
    def _forward(cls, value: object) -> str | float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            angle = float(value)
        elif isinstance(value, str) and value.strip().lower() in AXIS_NAMES + ("x", "y"):
            name = value.strip().lower()
            return {"x": "+x", "y": "+y"}.get(name, name)
        else:
            try:
                angle = float(str(value).strip().removesuffix("deg"))
            except ValueError:
                raise ValueError(
                    f"forward must be +x, -x, +y, -y, auto or an angle in degrees, not {value!r}") from None
        if not math.isfinite(angle):
            raise ValueError("forward angle must be finite")
        return angle % 360.0

    @field_validator("window")
    @classmethod
    def _window(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is not None and not value[1] > value[0]:
            raise ValueError(f"window end must be after its start, got {value}")
        return value

    @field_validator("seed", "expected_dot_px")
    @classmethod
    def _point(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is not None and not all(math.isfinite(v) for v in value):
            raise ValueError(f"a point must be finite x, y px, got {value}")
        return value

    @field_validator("roi")
    @classmethod
    def _roi(cls, value: tuple[int, int, int, int] | None) -> tuple[int, int, int, int] | None:
        if value is not None and (value[2] < 8 or value[3] < 8):
            raise ValueError(f"roi width and height must be at least 8 px, got {value}")
        return value

    @model_validator(mode="after")
    def _one_scale(self) -> TrackOptions:
        if self.px_per_mm is not None and self.calibration is not None:
            raise ValueError("give px_per_mm or calibration, not both")
        if self.min_dot_radius_px >= self.max_dot_radius_px:
            raise ValueError("min_dot_radius_px must be below max_dot_radius_px")
        if self.camera_height_mm is not None and self.dot_height_mm >= self.camera_height_mm:
            raise ValueError("dot_height_mm must be below camera_height_mm")
        return self

    def resolved_calibration(self) -> Calibration | None:
        """The pixel-to-mm mapping these options describe, with the parallax correction applied."""
        calibration = self.calibration
        if calibration is None and self.px_per_mm is not None:
            calibration = Calibration.from_px_per_mm(self.px_per_mm, rel_se=self.px_per_mm_rel_se)
        if calibration is not None and self.camera_height_mm is not None and self.dot_height_mm > 0:
            calibration = calibration.with_height_correction(self.camera_height_mm, self.dot_height_mm)
        return calibration
