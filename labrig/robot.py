"""Robot profiles: the model parameters of a physical bristle-bot, loaded from built-in or user TOML files."""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from labrig.analysis.model import RobotParams
from labrig.errors import ConfigError
from labrig.validation import one_line

_PROFILE_DIR = "profiles"
_ANGLE = re.compile(r"\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*(deg|°|rad)?\s*")
_PARAM_FIELDS = tuple(RobotParams.model_fields)


def parse_angle(value: Any) -> float:
    """Angle in radians from a number (radians) or a string such as `60 deg`, `60deg`, `1.05 rad`."""
    if isinstance(value, bool):
        raise ValueError("an angle must be a number or text such as '60 deg'")
    if isinstance(value, (int, float)):
        return float(value)
    match = _ANGLE.fullmatch(str(value))
    if not match:
        raise ValueError(f"cannot read angle {value!r}; write e.g. '60 deg' or '1.047 rad'")
    number, unit = float(match.group(1)), match.group(2)
    return math.radians(number) if unit in ("deg", "°") else number


class RobotProfile(BaseModel):
    """A robot as configured: its model parameters (SI), its build, and how drive volts map to amplitude."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str
    description: str = ""
    provenance: str = ""
    mass: float = Field(gt=0, description="kg")
    leg_length: float = Field(gt=0, description="m")
    theta0: float = Field(description="rad; TOML and --set accept '60 deg'")
    kappa: float = Field(gt=0, description="N m/rad")
    mu_s: float = Field(ge=0)
    mu_k: float = Field(ge=0)
    g: float = Field(default=9.8, gt=0, description="m/s^2")
    damping: float = Field(default=0.0, ge=0, description="N m s/rad")
    legs: int = Field(default=12, ge=1)
    leg_diameter: float = Field(default=0.8e-3, gt=0, description="m")
    youngs_modulus: float = Field(default=2.8e9, gt=0, description="Pa")
    drive_amplitude_per_volt: float = Field(gt=0, description="m of drive amplitude per volt at the PZT")

    @field_validator("theta0", mode="before")
    @classmethod
    def _angle(cls, value: Any) -> float:
        angle = parse_angle(value)
        if not 0.0 < angle < math.pi / 2:
            raise ValueError(f"{value!r} is outside (0, 90) deg; write e.g. '60 deg' (a bare number is radians)")
        return angle

    @model_validator(mode="after")
    def _params_valid(self) -> RobotProfile:
        try:
            RobotParams(**{name: getattr(self, name) for name in _PARAM_FIELDS})
        except ValidationError as exc:
            raise ValueError(one_line(exc)) from None
        return self

    @property
    def params(self) -> RobotParams:
        """The model parameters of this robot."""
        return RobotParams(**{name: getattr(self, name) for name in _PARAM_FIELDS})

    def amplitude_for(self, volts: float) -> float:
        """Drive displacement amplitude in metres for `volts` peak at the PZT."""
        if not (math.isfinite(volts) and volts >= 0.0):
            raise ConfigError(f"drive voltage {volts!r} V is not a non-negative number", "give volts >= 0, e.g. 75")
        return volts * self.drive_amplitude_per_volt


def builtin_profiles() -> list[str]:
    """Names of the profiles shipped with labrig."""
    folder = resources.files("labrig").joinpath(_PROFILE_DIR)
    return sorted(item.name[: -len(".toml")] for item in folder.iterdir() if item.name.endswith(".toml"))


def _read_source(name_or_path: str) -> tuple[str, str]:
    """(TOML text, default name) of a built-in profile name or a TOML path."""
    if name_or_path in builtin_profiles():
        text = resources.files("labrig").joinpath(_PROFILE_DIR, f"{name_or_path}.toml").read_text("utf-8")
        return text, name_or_path
    path = Path(name_or_path).expanduser()
    if path.is_file():
        try:
            return path.read_text("utf-8"), path.stem
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read robot profile {str(path)!r} ({exc})",
                              "check the file's permissions and encoding") from None
    known = ", ".join(builtin_profiles())
    if path.suffix.lower() == ".toml" or "/" in name_or_path:
        raise ConfigError(f"unknown robot profile {str(path)!r}: no such file",
                          f"check the path, or use a built-in profile ({known})")
    raise ConfigError(f"unknown robot profile {name_or_path!r}", f"use one of {known} or a path to a .toml file")


def _parse_overrides(overrides: Iterable[str]) -> dict[str, Any]:
    fields = RobotProfile.model_fields
    parsed: dict[str, Any] = {}
    for item in overrides:
        key, sep, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not sep or not key:
            raise ConfigError(f"cannot read override {item!r}", "write key=value, e.g. --set kappa=0.1")
        if key not in fields:
            raise ConfigError(f"unknown robot field {key!r} in --set {item}", f"use one of {', '.join(fields)}")
        if key in ("name", "description", "provenance", "theta0"):
            parsed[key] = raw
            continue
        try:
            parsed[key] = int(raw) if key == "legs" else float(raw)
        except ValueError:
            kind = "a whole number" if key == "legs" else "a number in SI units"
            raise ConfigError(f"cannot read {key}={raw!r}", f"give {kind}, e.g. --set {key}=...") from None
    return parsed


def load_robot(name_or_path: str, overrides: Iterable[str] = ()) -> RobotProfile:
    """Load a built-in profile (`60deg`, `45deg`) or a TOML file, then apply `key=value` overrides."""
    return robot_variants(name_or_path, [list(overrides)])[0]


def robot_variants(name_or_path: str, overrides: Iterable[Iterable[str]]) -> list[RobotProfile]:
    """`load_robot` for each list of overrides, reading and parsing the profile once (a study's parameter sets)."""
    text, default_name = _read_source(name_or_path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"robot profile {name_or_path!r} is not valid TOML ({exc})",
                          "fix the file's syntax (see the built-in profiles for an example)") from None
    data.setdefault("name", default_name)
    profiles = []
    for changes in overrides:
        try:
            profiles.append(RobotProfile(**{**data, **_parse_overrides(changes)}))
        except ValidationError as exc:
            raise ConfigError(f"robot profile {name_or_path!r} is invalid ({one_line(exc)})",
                              "fix that field in the file or with --set key=value") from None
    return profiles
