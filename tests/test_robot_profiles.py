"""Robot profiles: the shipped 60deg/45deg TOML files, overrides and one-line errors."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from labrig.analysis.model import RobotParams
from labrig.errors import LabrigError
from labrig.robot import RobotProfile, builtin_profiles, load_robot


@pytest.mark.parametrize(("name", "degrees"), [("60deg", 60.0), ("45deg", 45.0)])
def test_builtin_profiles_hold_the_papers_table(name: str, degrees: float) -> None:
    profile = load_robot(name)
    assert profile.name == name
    assert profile.mass == pytest.approx(0.27e-3)
    assert profile.leg_length == pytest.approx(2.7e-3)
    assert profile.theta0 == pytest.approx(math.radians(degrees))
    assert (profile.mu_s, profile.mu_k) == (0.36, 0.32)
    assert (profile.legs, profile.leg_diameter, profile.youngs_modulus) == (12, 0.8e-3, 2.8e9)
    assert profile.kappa == 25.58
    assert "0.1" in profile.provenance and "1.14e5" in profile.provenance
    assert profile.amplitude_for(75.0) == pytest.approx(1e-8, rel=1e-12)
    assert isinstance(profile.params, RobotParams)
    assert profile.params.theta0 == profile.theta0


def test_shipped_kappa_matches_the_supplements_natural_frequency() -> None:
    p = load_robot("60deg").params
    assert math.sqrt(p.kappa / (p.mass * p.leg_length**2)) == pytest.approx(1.14e5, rel=1e-4)


def test_builtin_names() -> None:
    assert {"60deg", "45deg"} <= set(builtin_profiles())


def test_overrides_replace_fields() -> None:
    profile = load_robot("60deg", ["kappa=0.1", "theta0=50deg", "legs=6", "description=test rig"])
    assert profile.kappa == 0.1
    assert profile.theta0 == pytest.approx(math.radians(50))
    assert profile.legs == 6
    assert profile.description == "test rig"
    assert load_robot("60deg").kappa == 25.58  # the shipped file is untouched


def test_a_toml_path_stands_in_for_a_profile(tmp_path: Path) -> None:
    source = load_robot("45deg")
    text = f"""
name = "heavy"
mass = 0.5e-3
leg_length = 3e-3
theta0 = "40 deg"
kappa = 30.0
mu_s = 0.4
mu_k = 0.3
drive_amplitude_per_volt = {source.drive_amplitude_per_volt!r}
"""
    path = tmp_path / "heavy.toml"
    path.write_text(text)
    profile = load_robot(str(path), ["mu_k=0.25"])
    assert profile.name == "heavy" and profile.mass == 0.5e-3 and profile.mu_k == 0.25
    assert profile.g == 9.8 and profile.damping == 0.0  # defaults


def test_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    path = tmp_path / "mybot.toml"
    builtin = Path(__file__).parents[1] / "labrig" / "profiles" / "60deg.toml"
    text = "\n".join(line for line in builtin.read_text().splitlines() if not line.startswith("name ="))
    path.write_text(text)
    assert load_robot(str(path)).name == "mybot"


def test_profile_round_trips_through_a_dump() -> None:
    profile = load_robot("45deg", ["kappa=20"])
    assert RobotProfile.model_validate(profile.model_dump()) == profile


@pytest.mark.parametrize(("overrides", "message"), [
    (["foo=1"], "unknown robot field 'foo'"),
    (["kappa"], "write key=value"),
    (["kappa=abc"], "cannot read kappa"),
    (["kappa=-1"], "kappa"),
    (["legs=2.5"], "whole number"),
    (["theta0=60"], "bare number is radians"),
    (["theta0=95deg"], "outside"),
    (["mu_k=0.9"], "backward slip"),
])
def test_bad_overrides_give_one_line_errors(overrides: list[str], message: str) -> None:
    with pytest.raises(LabrigError, match=message) as info:
        load_robot("60deg", overrides)
    assert "\n" not in str(info.value)
    assert info.value.fix


def test_missing_and_broken_files_give_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(LabrigError, match="unknown robot profile") as info:
        load_robot(str(tmp_path / "absent.toml"))
    assert "60deg" in str(info.value)
    broken = tmp_path / "broken.toml"
    broken.write_text("mass = [unclosed")
    with pytest.raises(LabrigError, match="not valid TOML") as info:
        load_robot(str(broken))
    assert "\n" not in str(info.value)
    extra = tmp_path / "extra.toml"
    extra.write_text('name = "x"\ncolour = "red"\n')
    with pytest.raises(LabrigError, match="unknown field.*colour"):
        load_robot(str(extra))
    partial = tmp_path / "partial.toml"
    partial.write_text('name = "x"\nmass = 1e-3\n')
    with pytest.raises(LabrigError, match="missing field.*leg_length"):
        load_robot(str(partial))


def test_negative_volts_are_refused() -> None:
    with pytest.raises(LabrigError, match="volts"):
        load_robot("60deg").amplitude_for(-5.0)


def test_damping_is_a_profile_field_overridable_on_the_command_line() -> None:
    from labrig.errors import ConfigError
    from labrig.robot import load_robot

    for name in ("60deg", "45deg"):
        assert load_robot(name).damping == 0.0  # the paper's zeta
    damped = load_robot("60deg", ["damping=1e-5"])
    assert damped.params.damping == 1e-5
    with pytest.raises(ConfigError, match="damping"):
        load_robot("60deg", ["damping=-1"])
