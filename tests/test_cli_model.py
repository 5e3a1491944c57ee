"""`labrig model info`, `labrig predict` and `labrig simulate`."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from labrig.cli.main import run


def test_model_info_prints_parameters_and_resonances_in_khz(capsys) -> None:
    assert run(["model", "info", "--robot", "60deg"]) == 0
    out = capsys.readouterr().out
    assert "25.58" in out and "36.2873" in out and "29.1067" in out and "54.3516" in out
    assert "paper" in out and "exact" in out and "stiff-leg" in out


def test_model_info_json_with_overrides(capsys) -> None:
    assert run(["model", "info", "--robot", "45deg", "--set", "kappa=0.1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["robot"]["kappa"] == 0.1
    assert data["resonances_khz"]["f_theta"] == pytest.approx(1.134, abs=1e-3)
    assert set(data["resonances_khz"]) >= {"f_yp", "f_yp_exact", "f_yp_approx", "f_yn", "f_yn_exact", "f_yn_approx"}


def test_predict_writes_csv_and_plot(tmp_path: Path, capsys) -> None:
    csv, png = tmp_path / "speeds.csv", tmp_path / "speeds.png"
    code = run(["predict", "--robot", "60deg", "--start", "30k", "--stop", "40k", "--step", "1k",
                "--out", str(csv), "--plot", str(png)])
    assert code == 0
    out = capsys.readouterr().out
    assert "forward peak" in out and "35 kHz" in out
    table = pd.read_csv(csv)
    assert list(table.columns[:2]) == ["freq_hz", "speed_mm_s"]
    assert {"normal_force_min_n", "max_lift_m", "negative_normal_fraction", "status"} <= set(table.columns)
    assert len(table) == 11 and table["freq_hz"].iloc[-1] == 40e3
    assert table.loc[table["speed_mm_s"].idxmax(), "freq_hz"] == 35e3
    assert png.stat().st_size > 10_000


def test_predict_default_grid_shows_the_papers_features(capsys) -> None:
    assert run(["predict", "--robot", "60deg"]) == 0
    out = capsys.readouterr().out
    assert "forward peak" in out and "at 35 kHz" in out
    assert "backward band" in out and "at 80 kHz" in out
    assert run(["predict", "--robot", "45deg"]) == 0
    assert "at 24 kHz" in capsys.readouterr().out


def test_simulate_writes_time_series_and_phase_portraits(tmp_path: Path, capsys) -> None:
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    code = run(["simulate", "--robot", "60deg", "--freq", "35k", "--duration", "0.3ms",
                "--out", str(csv), "--plot", str(png)])
    assert code == 0
    assert "mean speed" in capsys.readouterr().out
    table = pd.read_csv(csv)
    assert {"t_s", "x_m", "y_m", "theta_rad", "x_l_m", "regime", "normal_force_n"} <= set(table.columns)
    assert table["t_s"].iloc[-1] == pytest.approx(3e-4)
    assert set(table["regime"]) <= {-1, 0, 1}
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("argv", [
    ["model", "info", "--robot", "70deg"],
    ["model", "info", "--robot", "60deg", "--set", "kappa=-3"],
    ["predict", "--robot", "60deg", "--normal", "both"],
    ["predict", "--robot", "60deg", "--start", "50k", "--stop", "40k"],
    ["predict", "--robot", "60deg", "--step", "fast"],
    ["predict", "--robot", "60deg", "--out", "/nonexistent/folder/speeds.csv"],
    ["predict", "--robot", "60deg", "--plot", "speeds.jpg"],
    ["simulate", "--robot", "60deg", "--freq", "-3k"],
])
def test_user_mistakes_print_one_line_and_exit_2(argv: list[str], capsys) -> None:
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "Traceback" not in err
