"""Bench files: which instruments are on the bench, their limits and calibration, as TOML → pydantic."""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    field_validator,
    model_serializer,
    model_validator,
)

from labrig.errors import ConfigError
from labrig.validation import one_line

#: Built-in bench names, shipped in `labrig/bench_files/<name>.toml`.
BUILTIN_BENCHES = ("sim",)
SIM_RESOURCE = "sim"
#: `scheme:` at the start of a camera source (two letters at least, so a Windows drive letter `C:` stays a path).
URL_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]+:")
#: What a bench file (or a session's copy of it) may name as `visa_backend`: `@py`, `@ivi`, `@sim`, ...
VISA_BACKEND = re.compile(r"@[a-z][a-z0-9_]{0,31}")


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
    visa_backend: str = Field("@py", description="pyvisa backend: '@py' (pyvisa-py), '@ivi' or '' (NI-VISA/Keysight)")
    timeout_s: float = Field(2.0, gt=0, le=60)

    @field_validator("visa_backend")
    @classmethod
    def _backend_name(cls, value: str) -> str:
        """A file names a backend, never a library: pyvisa would load a path with ctypes (running its code)."""
        if value and not VISA_BACKEND.fullmatch(value):
            raise ValueError(f"{value!r} is not a VISA backend name ('@py', '@ivi', '@sim' or ''); a VISA library "
                             "path is given on the command line with --visa-library PATH, never in a file")
        return value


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


StartOn = Literal["time", "sync"]
#: Fields each camera backend adds to the common ones; a key of another backend is a migration error.
_BACKEND_ONLY_FIELDS: dict[str, tuple[str, ...]] = {}


class _CameraCommon(_Strict):
    """What every camera backend has: the recording settings, the image calibration and when recording starts.

    `start_on = "time"` starts each recording after the settle time on the host's clock; `"sync"` arms the
    camera before the drive is switched on and starts it on the generator's trigger (see docs/camera.md).
    """

    fps: float = Field(60.0, gt=0, le=1e6)
    width: int = Field(1280, gt=0, le=16384)
    height: int = Field(720, gt=0, le=16384)
    codec: Literal["MJPG", "FFV1", "raw"] = "MJPG"
    px_per_mm: float = Field(10.0, gt=0)
    forward: str = Field("+x", description="robot's forward direction in the image: +x, -x, +y, -y or degrees")
    start_on: StartOn = Field("time", description="start each recording after the settle time, or on the "
                                                  "generator's trigger")
    expected_dot_px: tuple[float, float] | None = Field(
        None, description="where the robot's dot is expected in the image, [x, y] px: when a video starts with two "
                          "plausible dots, the tracker takes the one nearest it")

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
    def _dot_in_frame(self) -> _CameraCommon:
        """The expected dot position must lie inside the recorded frame (width x height)."""
        if self.expected_dot_px is not None:
            x, y = self.expected_dot_px
            if not (0 <= x < self.width and 0 <= y < self.height):
                raise ValueError(f"camera.expected_dot_px [{x:g}, {y:g}] is outside the {self.width} x "
                                 f"{self.height} px frame; give [x, y] with 0 <= x < width and 0 <= y < height")
        return self

    @model_serializer(mode="wrap")
    def _without_unset_dot(self, handler: SerializerFunctionWrapHandler) -> dict[str, object]:
        """Leave `expected_dot_px` out when unset, so the plan hash of sessions made before it existed holds."""
        data = handler(self)
        if data.get("expected_dot_px", 0) is None:
            del data["expected_dot_px"]
        return data

    @model_validator(mode="before")
    @classmethod
    def _other_backends_fields(cls, data: object) -> object:
        """Drop another backend's unset keys (old flat manifests hold them as null); refuse set ones."""
        if not isinstance(data, dict):
            return data
        own = cls.model_fields
        backend = data.get("backend", "sim")
        cleaned = dict(data)
        for other, names in _BACKEND_ONLY_FIELDS.items():
            for name in names:
                if name in own or name not in cleaned:
                    continue
                if cleaned[name] is None or (name, cleaned[name]) == ("handoff_timeout_s", 120.0):
                    del cleaned[name]
                else:
                    raise ValueError(f"camera.{name} belongs to the {other} backend, not {backend!r}: "
                                     f"remove it, or set camera.backend = {other!r}")
        return cleaned


class SimCameraConfig(_CameraCommon):
    """The simulated camera of the sim bench (renders the simulated robot)."""

    backend: Literal["sim"] = "sim"


class OpenCVCameraConfig(_CameraCommon):
    """A UVC/USB camera, device path or local video file read through OpenCV (no URLs: docs/security.md)."""

    backend: Literal["opencv"]
    source: int | str = Field(description="opencv: device index, device path or local video file")

    @field_validator("source")
    @classmethod
    def _local_source(cls, value: int | str) -> int | str:
        """Only local devices and files: FFmpeg would open any URL (network, pipe:, concat:) named here."""
        if isinstance(value, int) and value < 0:
            raise ValueError("camera.source must be a device index ≥ 0, a device path or a local video file")
        if isinstance(value, str) and (URL_SCHEME.match(value) or any(c in value for c in "!|\x00")):
            raise ValueError(f"camera.source {value!r} is a URL or a pipeline; give a device index (0), a device "
                             "path (/dev/video0) or a local video file")
        return value


class FolderCameraConfig(_CameraCommon):
    """Vendor software (Photron FASTCAM Viewer and the like) that saves each recording into a folder."""

    backend: Literal["folder"]
    watch_dir: Path = Field(description="folder: where the vendor software saves recordings")
    handoff_timeout_s: float = Field(120.0, gt=0)


class BaslerCameraConfig(_CameraCommon):
    """A Basler camera through pylon (pypylon; `pip install -e '.[basler]'`), set and read back via GenICam."""

    backend: Literal["basler"]
    serial: str | None = Field(None, description="basler: the camera's serial number; none = the only one found")
    exposure_us: float = Field(2000.0, gt=0, le=1e7, description="basler: exposure time in µs")
    pixel_format: Literal["Mono8", "Mono12"] = "Mono8"
    offset_x: int = Field(0, ge=0, le=16384, description="basler: ROI offset from the sensor's left edge, px")
    offset_y: int = Field(0, ge=0, le=16384, description="basler: ROI offset from the sensor's top edge, px")
    trigger_line: str = Field("Line1", pattern=r"^Line[1-4]$",
                              description="basler: input line wired to the generator's Trig Out (start_on = sync)")


_BACKEND_ONLY_FIELDS.update({
    "opencv": ("source",), "folder": ("watch_dir", "handoff_timeout_s"),
    "basler": ("serial", "exposure_us", "pixel_format", "offset_x", "offset_y", "trigger_line"),
})
#: The camera backends a bench file may name, each with its config model.
CAMERA_CONFIGS: dict[str, type[_CameraCommon]] = {
    "sim": SimCameraConfig, "opencv": OpenCVCameraConfig, "folder": FolderCameraConfig,
    "basler": BaslerCameraConfig,
}
CameraConfig = Annotated[SimCameraConfig | OpenCVCameraConfig | FolderCameraConfig | BaslerCameraConfig,
                         Field(discriminator="backend")]


def _camera_backend(data: object) -> object:
    """`backend` defaults to sim (as before the split); an unknown one is named in one line."""
    if not isinstance(data, dict):
        return data
    backend = data.get("backend", "sim")
    if backend not in CAMERA_CONFIGS:
        raise ValueError(f"camera.backend {backend!r} is unknown; use one of {', '.join(CAMERA_CONFIGS)}")
    return {**data, "backend": backend}


class SafetyConfig(_Strict):
    """Hard limits checked for the whole plan before anything is switched on."""

    max_pzt_volts: float = Field(gt=0, description="largest peak voltage allowed at the PZT")
    max_drive_on_s: float = Field(60.0, gt=0, description="longest time the output may stay on in one step")


class SimRobotGap(_Strict):
    """Per-robot overrides of the reality gap (e.g. the paper-calibrated 60deg and 45deg robots)."""

    kappa_factor: float | None = Field(None, gt=0)
    freq_shift_hz: float | None = None
    speed_gain: float | None = Field(None, gt=0)
    backward_gain: float | None = Field(None, gt=0)
    freq_map_hz: list[tuple[float, float]] | None = None
    note: str = ""


class SimConfig(_Strict):
    """The simulated robot's reality gap, so that data and theory differ as they do in a lab."""

    kappa_factor: float = Field(0.95, gt=0, description="the sim robot's kappa relative to the profile's")
    damping: float | None = Field(None, ge=0, description="the sim robot's joint damping in N·m·s/rad "
                                                         "[default: the profile's]")
    mu_k_factor: float = Field(1.0, gt=0, description="the sim robot's mu_k relative to the profile's")
    freq_shift_hz: float = Field(200.0, description="the sim robot's features sit this much higher")
    speed_gain: float = Field(0.9, gt=0, description="measured speed relative to the model's")
    backward_gain: float = Field(1.0, gt=0, description="extra gain on backward (negative) speeds")
    freq_map_hz: list[tuple[float, float]] = Field(
        default_factory=list,
        description="(bench Hz, model Hz) knots: at a bench frequency the sim robot walks as its model does at "
                    "the mapped one (linear between knots, the end slopes beyond them; empty = identity)")
    scatter_rel: float = Field(0.05, ge=0, description="relative speed scatter between repeats (1 sigma)")
    scatter_abs_mm_s: float = Field(0.3, ge=0, description="absolute speed scatter between repeats (1 sigma)")
    noise_sigma: float = Field(4.0, ge=0, description="camera noise, grey levels")
    seed: int = 1
    link: Literal["socket", "vxi11", "usb"] = Field(
        "socket", description="how the sim world's emulated generator is reached through pyvisa-py: a raw SCPI "
                              "socket, VXI-11 (portmapper-free host,port form) or USBTMC on an emulated USB bus")
    robots: dict[str, SimRobotGap] = Field(default_factory=dict,
                                           description="per-robot overrides, keyed by the profile's name")

    @field_validator("freq_map_hz")
    @classmethod
    def _increasing_knots(cls, knots: list[tuple[float, float]]) -> list[tuple[float, float]]:
        if any(not (math.isfinite(a) and math.isfinite(b)) for a, b in knots):
            raise ValueError("freq_map_hz knots must be finite numbers of Hz")
        if any(b[0] <= a[0] or b[1] <= a[1] for a, b in zip(knots, knots[1:])):
            raise ValueError("freq_map_hz knots must increase in both bench and model frequency")
        return knots

    def for_robot(self, name: str) -> SimConfig:
        """The gap for the robot profile `name`: its overrides applied over the bench-wide values."""
        override = self.robots.get(name)
        if override is None:
            return self
        changes = {k: v for k, v in override.model_dump(exclude={"note"}).items() if v is not None}
        return self.model_copy(update=changes)

    def model_frequency(self, bench_hz: float) -> float:
        """The model frequency the sim robot behaves at when driven at `bench_hz` (map, then shift)."""
        f = bench_hz
        if self.freq_map_hz:
            xs = [a for a, _ in self.freq_map_hz]
            ys = [b for _, b in self.freq_map_hz]
            if len(xs) == 1:
                f = f + ys[0] - xs[0]
            elif f <= xs[0]:
                f = ys[0] + (f - xs[0]) * (ys[1] - ys[0]) / (xs[1] - xs[0])
            elif f >= xs[-1]:
                f = ys[-1] + (f - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2])
            else:
                import bisect

                i = bisect.bisect_right(xs, f)
                f = ys[i - 1] + (f - xs[i - 1]) * (ys[i] - ys[i - 1]) / (xs[i] - xs[i - 1])
        return f - self.freq_shift_hz


class BenchConfig(_Strict):
    """One bench: generator → amplifier → PZT, filmed by a camera, under safety limits."""

    name: str
    description: str = ""
    generator: GeneratorConfig
    amplifier: AmplifierConfig
    pzt: PZTConfig
    camera: CameraConfig = SimCameraConfig()
    safety: SafetyConfig
    sim: SimConfig | None = None

    @field_validator("camera", mode="before")
    @classmethod
    def _camera(cls, data: object) -> object:
        return _camera_backend(data)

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
        raise ConfigError(
            f"bench file {origin}: {one_line(exc)}",
            "see labrig/bench_files/real-example.toml for every field and its meaning",
        ) from None


def _read_bench_text(name_or_path: str) -> tuple[str, str]:
    if name_or_path in BUILTIN_BENCHES:
        return resources.files("labrig.bench_files").joinpath(f"{name_or_path}.toml").read_text(), name_or_path
    path = Path(name_or_path)
    if path.is_dir():
        raise ConfigError(f"bench file {name_or_path!r} is a folder, not a file",
                          "give the path of a .toml bench file inside it, or a built-in bench "
                          f"({', '.join(BUILTIN_BENCHES)})")
    if not path.is_file() and (path.suffix.lower() == ".toml" or "/" in name_or_path):
        raise ConfigError(f"no such file: bench file {name_or_path!r}",
                          f"check the path, or use a built-in bench ({', '.join(BUILTIN_BENCHES)})")
    if not path.is_file():
        raise ConfigError(
            f"no bench named {name_or_path!r}",
            f"use one of {', '.join(BUILTIN_BENCHES)} or the path of a bench TOML file",
        )
    return path.read_text(encoding="utf-8"), str(path)
