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
    ["predict", "--robot", "60deg", "--out", "/etc/hostname/folder/speeds.csv"],  # a file where a folder must be
    ["predict", "--robot", "60deg", "--plot", "speeds.jpg"],
    ["simulate", "--robot", "60deg", "--freq", "-3k"],
])
def test_user_mistakes_print_one_line_and_exit_2(argv: list[str], capsys) -> None:
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "Traceback" not in err


def test_predict_steady_prints_a_status_per_row(tmp_path: Path, capsys) -> None:
    csv = tmp_path / "steady.csv"
    assert run(["predict", "--robot", "60deg", "--steady", "--start", "30k", "--stop", "40k", "--step", "5k"]) == 0
    out = capsys.readouterr().out
    assert "steady state within 100 ms" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.strip()[:2] in ("30", "35", "40")}
    assert rows["30"][2] == "steady" and rows["35"][1] == "nan" and rows["35"][2] == "breakdown"
    assert run(["predict", "--robot", "60deg", "--steady", "--start", "80k", "--stop", "80k",
                "--max-duration", "100ms", "--out", str(csv)]) == 0
    table = pd.read_csv(csv)
    assert list(table.columns[:3]) == ["freq_hz", "speed_mm_s", "status"] and table["status"][0] == "steady"


def test_predict_unilateral_runs_the_1khz_grid_with_a_status_per_row(capsys) -> None:
    assert run(["predict", "--robot", "60deg", "--normal", "unilateral"]) == 0
    out = capsys.readouterr().out
    assert "normal=unilateral" in out and "the paper's transient" in out
    statuses = [line.split()[2] for line in out.splitlines()
                if len(line.split()) == 6 and line.split()[0].replace(".", "").isdigit()]
    assert len(statuses) == 91 and set(statuses) <= {"ok", "grazing", "breakdown", "chatter"}


@pytest.mark.slow
def test_simulate_reports_a_breakdown_as_a_status_and_warns_about_transients(capsys) -> None:
    assert run(["simulate", "--robot", "60deg", "--freq", "35k", "--duration", "19ms"]) == 0
    out = capsys.readouterr().out
    assert "status: breakdown at 18.3" in out and "NaN" in out and "e+29" not in out
    assert run(["simulate", "--robot", "60deg", "--freq", "80k", "--duration", "2ms"]) == 0
    assert "not steady" in capsys.readouterr().out


def test_simulate_names_the_frequency_when_the_run_is_too_long(capsys) -> None:
    assert run(["simulate", "--freq", "1e9"]) == 2
    err = capsys.readouterr().err
    assert "--freq 1e9" in err and "cycles" in err and "--duration 2ms is out of range" not in err


@pytest.mark.parametrize(("argv", "needle"), [
    (["fit", "no-such-session", "--param", "mass"], "cannot fit mass"),
    (["fit", "no-such-session", "--param", ","], "names nothing"),
    (["predict", "--steady", "--engine", "reference"], "fast engine only"),
    (["predict", "--steady", "--max-duration", "1ms", "--start", "10k", "--stop", "10k"], "drive periods"),
])
def test_model_option_mistakes_name_the_problem(argv: list[str], needle: str, capsys) -> None:
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err
