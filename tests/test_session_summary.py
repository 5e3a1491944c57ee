"""`labrig sessions show` and its `--json` summary: the step count and the peak estimates with their errors."""

from __future__ import annotations

import json

import pytest
from session_factory import make_session

from labrig.cli.main import run


@pytest.fixture(scope="module")
def session_path(tmp_path_factory):  # noqa: ANN001, ANN201
    """A synthetic 60deg session around its forward peak, 3 repeats on a 0.25-kHz grid."""
    folder = tmp_path_factory.mktemp("summary") / "sessions"
    return make_session(folder, start_hz=28e3, stop_hz=34e3, step_hz=250.0, repeats=3).path


def test_json_summary_has_steps_and_peaks(session_path, capsys) -> None:  # noqa: ANN001
    assert run(["sessions", "show", str(session_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 25 * 3 and summary["planned_steps"] == 75
    forward = summary["forward_peak"]
    assert set(forward) >= {"freq_hz", "freq_se_hz", "speed_mm_s", "speed_se_mm_s"}
    assert 28e3 < forward["freq_hz"] < 34e3 and forward["freq_se_hz"] > 0 and forward["speed_mm_s"] > 0
    backward = summary["backward_peak"]  # this robot drifts backward below its forward band: at the range's end
    assert backward["speed_mm_s"] < 0 and backward["freq_hz"] == 28e3 and backward["method"] == "grid"
    assert "repeats" in summary["peak_se_kind"]


def test_show_prints_the_peaks_with_their_errors(session_path, capsys) -> None:  # noqa: ANN001
    assert run(["sessions", "show", str(session_path)]) == 0
    out = capsys.readouterr().out
    assert "forward peak: +" in out and " ± " in out and "standard errors" in out
    assert "backward peak: -" in out and "(grid, 1 point" in out


def test_json_of_a_session_without_steps_has_null_peaks(tmp_path, capsys) -> None:  # noqa: ANN001
    session = make_session(tmp_path / "sessions", start_hz=30e3, stop_hz=31e3, record_steps=False)
    assert run(["sessions", "show", str(session.path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 0 and summary["forward_peak"] is None and summary["backward_peak"] is None
