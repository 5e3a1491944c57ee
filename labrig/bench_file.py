"""Bench files: which instruments are on the bench, their limits and calibration, as TOML → pydantic."""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from labrig.errors import ConfigError

#: Built-in bench names, shipped in `labrig/bench_files/<name>.toml`.
BUILTIN_BENCHES = ("sim",)
SIM_RESOURCE = "sim"


#: The gain range accepted when the bench file gives none: [unverified] no public 7602M manual was found
#: (research/instruments.md); set `gain_range_v_per_v` from the unit's own manual.
DEFAULT_GAIN_RANGE_V_PER_V = (1.0, 100.0)


class _Strict(BaseModel):
    # allow_inf_nan=False: `inf`/`nan` in a bench file is refused naming the field (it could not be stored in
    # session.json, and no limit or calibration is meaningful as infinity)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class GeneratorConfig(_Strict):
    """The function generator: a VISA resource string, or `sim` for the built-in emulator on loopback."""

    model: Literal["agilent-33220a"] = "agilent-33220a"
    resource: str = Field(description="VISA resource string, or 'sim' to start the 33220A emulator")
    visa_backend: str = Field("@py", description="pyvisa backend: '@py' (pyvisa-py) or '' for NI-VISA/Keysight")
    timeout_s: float = Field(2.0, gt=0, le=60)


class AmplifierConfig(_Strict):
    """A manually set gain stage (the 7602M has no remote interface): values read off its panel and manual."""

    model: Literal["krohn-hite-7602m"] = "krohn-hite-7602m"
    gain_v_per_v: float = Field(gt=0, description="voltage gain as set on the front panel")
    max_output_v_peak: float = Field(gt=0)
    max_current_a_peak: float = Field(gt=0)
    input_impedance_ohm: float = Field(gt=0, description="sets the generator's OUTP:LOAD (>10 kOhm → INF)")
    slew_v_per_us: float | None = Field(None, gt=0)
    gain_range_v_per_v: tuple[float, float] = Field(DEFAULT_GAIN_RANGE_V_PER_V,
                                                    description="lowest and highest gain the amplifier's manual "
                                                                "documents for its gain control")

    @model_validator(mode="after")
    def _gain_in_range(self) -> AmplifierConfig:
        low, high = self.gain_range_v_per_v
        if not 0 < low <= high:
            raise ValueError(f"gain_range_v_per_v must be [low, high] with 0 < low <= high, got [{low}, {high}]")
        if not low <= self.gain_v_per_v <= high:
            raise ValueError(f"gain_v_per_v = {self.gain_v_per_v:g} is outside the amplifier's documented range "
                             f"{low:g}–{high:g} V/V (gain_range_v_per_v)")
        return self

    @property
    def generator_load_ohm(self) -> float:
        """The OUTP:LOAD setting that makes the generator's displayed voltage the voltage at this input."""
        return math.inf if self.input_impedance_ohm > 10e3 else self.input_impedance_ohm


class PZTConfig(_Strict):
    """The actuator as the amplifier sees it: essentially a capacitance."""

    capacitance_f: float = Field(gt=0, lt=1e-3)


class CameraConfig(_Strict):
    """Which camera records each step, its settings and the image calibration."""

    backend: Literal["sim", "opencv", "folder"] = "sim"
    fps: float = Field(60.0, gt=0, le=1e6)
    width: int = Field(1280, gt=0, le=16384)
    height: int = Field(720, gt=0, le=16384)
    codec: Literal["MJPG", "FFV1", "raw"] = "MJPG"
    px_per_mm: float = Field(10.0, gt=0)
    forward: str = Field("+x", description="robot's forward direction in the image: +x, -x, +y, -y or degrees")
    source: int | str | None = Field(None, description="opencv: device index or stream URL")
    watch_dir: Path | None = Field(None, description="folder: where the vendor software saves recordings")
    handoff_timeout_s: float = Field(120.0, gt=0)

    @field_validator("forward")
    @classmethod
    def _forward(cls, value: str) -> str:
        if value in ("+x", "-x", "+y", "-y"):
            return value
        try:
            float(value)
        except ValueError:
            raise ValueError("forward must be +x, -x, +y, -y or an angle in degrees") from None
        return value

    @model_validator(mode="after")
    def _backend_fields(self) -> CameraConfig:
        if self.backend == "opencv" and self.source is None:
            raise ValueError("camera.source is required for the opencv backend (device index or URL)")
        if self.backend == "folder" and self.watch_dir is None:
            raise ValueError("camera.watch_dir is required for the folder backend")
        return self


class SafetyConfig(_Strict):
    """Hard limits checked for the whole plan before anything is switched on."""

    max_pzt_volts: float = Field(gt=0, description="largest peak voltage allowed at the PZT")
    max_drive_on_s: float = Field(60.0, gt=0, description="longest time the output may stay on in one step")


class SimConfig(_Strict):
    """The simulated robot's reality gap, so that data and theory differ as they do in a lab."""

    kappa_factor: float = Field(0.95, gt=0, description="the sim robot's kappa relative to the profile's")
    freq_shift_hz: float = Field(200.0, description="the sim robot's features sit this much higher")
    speed_gain: float = Field(0.9, gt=0, description="measured speed relative to the model's")
    scatter_rel: float = Field(0.05, ge=0, description="relative speed scatter between repeats (1 sigma)")
    scatter_abs_mm_s: float = Field(0.3, ge=0, description="absolute speed scatter between repeats (1 sigma)")
    noise_sigma: float = Field(4.0, ge=0, description="camera noise, grey levels")
    seed: int = 1


class BenchConfig(_Strict):
    """One bench: generator → amplifier → PZT, filmed by a camera, under safety limits."""

    name: str
    description: str = ""
    generator: GeneratorConfig
    amplifier: AmplifierConfig
    pzt: PZTConfig
    camera: CameraConfig = CameraConfig()
    safety: SafetyConfig
    sim: SimConfig | None = None

    @property
    def is_simulated(self) -> bool:
        return self.generator.resource == SIM_RESOURCE

    @model_validator(mode="after")
    def _consistent(self) -> BenchConfig:
        if self.safety.max_pzt_volts > self.amplifier.max_output_v_peak:
            raise ValueError(
                f"safety.max_pzt_volts ({self.safety.max_pzt_volts} V) exceeds the amplifier's "
                f"max_output_v_peak ({self.amplifier.max_output_v_peak} V)")
        return self


def load_bench(name_or_path: str | Path) -> BenchConfig:
    """Load a built-in bench by name (`sim`) or a bench TOML file; one-line `ConfigError` on any problem."""
    text, origin = _read_bench_text(str(name_or_path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"bench file {origin} is not valid TOML ({exc})", "fix the syntax at that line") from None
    data.setdefault("name", Path(origin).stem)
    try:
        return BenchConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise ConfigError(
            f"bench file {origin}: {where}: {first['msg']}",
            "see labrig/bench_files/real-example.toml for every field and its meaning",
        ) from None


def _read_bench_text(name_or_path: str) -> tuple[str, str]:
    if name_or_path in BUILTIN_BENCHES:
        return resources.files("labrig.bench_files").joinpath(f"{name_or_path}.toml").read_text(), name_or_path
    path = Path(name_or_path)
    if not path.is_file():
        raise ConfigError(
            f"no bench named {name_or_path!r}",
            f"use one of {', '.join(BUILTIN_BENCHES)} or the path of a bench TOML file",
        )
    return path.read_text(encoding="utf-8"), str(path)
