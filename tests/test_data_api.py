"""Issue 33: `labrig.open_session` / `open_sessions` on real sim sessions — every field, a resumed session with a
re-recorded step, a one-repeat session, the report's numbers equal to the API's, nothing written, hostile input."""

from __future__ import annotations

import math
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from runner_helpers import new_session, raise_in
from runner_helpers import run as run_runner

import labrig
from labrig.analysis.compare import aggregate_repeats
from labrig.cli.main import run
from labrig.errors import LabrigError, SessionError
from labrig.plan import SweepPlan
from labrig.predictions import write_steady_predictions
from labrig.report import build_report, fit_session
from labrig.report import format as fmt
from labrig.runner import RunnerHooks
from labrig.session.store import Session

PLAN = dict(start_hz=30e3, stop_hz=32e3, step_hz=1e3, settle_s=0.1, record_s=0.3)
RE_RECORDED = "r01_0030000Hz"


@pytest.fixture(scope="module")
def resumed(tmp_path_factory) -> Path:
    """2 repeats of 30–32 kHz: interrupted before its 4th step, the first step's video then damaged, resumed (that
    step is voided and recorded again), fitted (kappa) and given a stored steady-state prediction."""
    root = tmp_path_factory.mktemp("resumed")
    session = new_session(root, SweepPlan(repeats=2, **PLAN))
    with pytest.raises(KeyboardInterrupt):
        run_runner(session, RunnerHooks(phase=raise_in("configure", 4, KeyboardInterrupt())))
    first = next(r for r in session.steps() if r.step_id == RE_RECORDED)
    video = session.path / first.video
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    run_runner(Session.open(session.path))
    opened = Session.open(session.path)
    assert opened.manifest.status == "complete"
    fit_session(opened, params=("kappa",))
    plan_f = opened.manifest.plan.frequencies()
    steady = pd.DataFrame({"freq_hz": np.r_[plan_f, plan_f + 500.0], "speed_mm_s": [20.0, 35.0, np.nan] * 2,
                           "grid": ["plan"] * 3 + ["fine"] * 3, "status": ["steady", "steady", "breakdown"] * 2})
    write_steady_predictions(opened.path, steady)
    return opened.path


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    """One repeat of 30–32 kHz, recorded in one go."""
    session = new_session(tmp_path_factory.mktemp("single"), SweepPlan(repeats=1, **PLAN))
    run_runner(session)
    return session.path


def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(folder).as_posix(): (p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


# ---- the manifest ---------------------------------------------------------------------------------------------

def test_manifest_robot_bench_plan_and_provenance(resumed):
    data = labrig.open_session(resumed)
    stored = Session.open(resumed).manifest
    assert data.session_id == stored.session_id and data.path == resumed and data.status == "complete"
    assert data.manifest == stored and data.robot.name == "60deg" and data.robot_name == stored.robot_name
    assert data.bench.name == "sim" and data.plan == stored.plan and data.plan.repeats == 2
    assert data.provenance == stored.invocations[0].provenance and data.provenance.labrig_version == labrig.__version__
    assert len(data.invocations) == 2  # the interrupted run and the resume
    assert data.analyses == ["fit-kappa"]
    assert re.match(r"<SessionData .*60deg, complete, 6 of 6 steps>", repr(data))


def test_by_id_latest_and_copies(resumed):
    by_id = labrig.open_session(resumed.name, sessions_dir=resumed.parent)
    latest = labrig.open_session("latest", sessions_dir=resumed.parent)
    assert by_id.path == latest.path == resumed
    manifest = by_id.manifest
    manifest.robot_name = "changed"
    speeds = by_id.speeds
    speeds["speed_mm_s"] = 0.0
    assert by_id.manifest.robot_name == "60deg" and by_id.speeds["speed_mm_s"].ne(0).all()  # copies handed out
    assert labrig.open_session(by_id) is by_id


# ---- the journal ----------------------------------------------------------------------------------------------

def test_steps_one_row_per_attempt_with_the_one_in_force_marked(resumed):
    data = labrig.open_session(resumed)
    steps = data.steps
    assert len(steps) == 7 and steps["in_force"].sum() == 6
    assert list(steps["journal_line"]) == sorted(steps["journal_line"])
    voided = steps[~steps["in_force"]]
    assert list(voided["step_id"]) == [RE_RECORDED] and list(voided["attempt"]) == [1]
    assert list(voided["state"]) == ["voided"] and voided["void_reason"].iloc[0]
    redone = steps[(steps["step_id"] == RE_RECORDED) & steps["in_force"]]
    assert list(redone["attempt"]) == [2] and list(redone["state"]) == ["in force"]
    in_force = steps[steps["in_force"]]
    assert [(r.step_id, r.attempt) for r in in_force.itertuples()] == \
        [(r.step_id, r.attempt) for r in Session.open(resumed).steps()]  # the store's own rule
    assert in_force["analysed"].all()
    assert str(steps["output_on_utc"].dtype).startswith("datetime64") and steps["drive_on_s"].gt(0).all()
    assert steps["sim_true_speed_mm_s"].notna().all()


# ---- speeds and the statistics --------------------------------------------------------------------------------

def test_speeds_are_tidy_with_quality_and_flags(resumed):
    data = labrig.open_session(resumed)
    speeds = data.speeds
    raw = pd.read_csv(resumed / "speeds.csv")
    assert list(speeds.columns[:6]) == ["run", "freq_hz", "speed_mm_s", "speed_se_mm_s", "quality", "flags"]
    assert len(speeds) == 6 and sorted(speeds["step_id"]) == sorted(raw["step_id"])
    merged = speeds.merge(raw, on="step_id", suffixes=("", "_raw"))
    assert np.allclose(merged["speed_mm_s"], merged["speed_mm_s_raw"])
    assert np.allclose(merged["speed_se_mm_s"], merged["speed_se_mm_s_raw"])
    assert (speeds["quality"] == "ok").all() and (speeds["flags"] == "").all()
    assert speeds["speed_se_mm_s"].gt(0).all()


def test_summary_per_frequency_is_mean_scatter_and_n(resumed):
    data = labrig.open_session(resumed)
    summary = data.summary
    raw = pd.read_csv(resumed / "speeds.csv")
    grouped = raw.groupby("freq_hz")["speed_mm_s"]
    assert list(summary["freq_hz"]) == [30e3, 31e3, 32e3] and list(summary["n"]) == [2, 2, 2]
    assert np.allclose(summary["mean_mm_s"], grouped.mean().to_numpy())
    assert np.allclose(summary["std_mm_s"], grouped.std(ddof=1).to_numpy())  # the scatter between repeats
    assert np.allclose(summary["bar_mm_s"], summary["std_mm_s"])
    curve = aggregate_repeats(raw)
    assert np.allclose(summary["sem_mm_s"], curve.sem_mm_s)
    assert summary.attrs["error_kind"] == "std between repeats" and summary.attrs["repeats"] == 2
    nominal = pd.read_csv(resumed / "predictions.csv").query("grid == 'plan'").sort_values("freq_hz")
    assert np.allclose(summary["nominal_mm_s"], nominal["speed_mm_s"])
    assert data.regions is not None and data.regions.forward is not None


def test_one_repeat_session_has_tracking_only_bars(single):
    data = labrig.open_session(single)
    summary = data.summary
    assert list(summary["n"]) == [1, 1, 1] and summary["std_mm_s"].isna().all()
    assert np.allclose(summary["bar_mm_s"], summary["tracking_se_mm_s"]) and summary["bar_mm_s"].gt(0).all()
    assert summary.attrs["error_kind"] == "tracking-only"
    assert summary["sem_mm_s"].ge(summary["tracking_se_mm_s"]).all()
    assert len(data.steps) == 3 and data.steps["in_force"].all() and len(data.invocations) == 1
    assert data.fits == {} and data.analyses == []
    assert set(data.predictions["model"]) == {"nominal"}


# ---- predictions and fits -------------------------------------------------------------------------------------

def test_predictions_nominal_and_steady(resumed):
    predictions = labrig.open_session(resumed).predictions
    assert list(predictions.columns[:5]) == ["model", "grid", "freq_hz", "speed_mm_s", "status"]
    nominal = predictions[predictions["model"] == "nominal"]
    stored = pd.read_csv(resumed / "predictions.csv")
    assert len(nominal) == len(stored) and set(nominal["grid"]) == {"plan", "fine"}
    steady = predictions[predictions["model"] == "steady"]
    assert len(steady) == 6 and list(steady["status"][:3]) == ["steady", "steady", "breakdown"]
    assert steady["speed_mm_s"].isna().sum() == 2


def test_fits_parameters_uncertainties_correlation_chi2(resumed):
    data = labrig.open_session(resumed)
    fit = data.fits["fit-kappa"]
    stored = fit.stored.result
    assert list(fit.params.index) == ["kappa"] and fit.params.loc["kappa", "value"] == stored.kappa
    assert math.isfinite(fit.params.loc["kappa", "err"]) and fit.params.loc["kappa", "err"] == stored.kappa_err
    assert fit.params.loc["kappa", "nominal"] == pytest.approx(data.robot.params.kappa)
    assert fit.correlation.shape == (1, 1) and fit.correlation.loc["kappa", "kappa"] == pytest.approx(1.0)
    # dof: frequencies less fitted parameters, less any the fit left out as chaotic (stored.chaotic_hz)
    assert fit.chi2 == stored.chi2 and fit.dof == stored.dof >= 1
    assert fit.chi2_reduced == pytest.approx(stored.chi2 / stored.dof)
    assert fit.curve == "transient" and (fit.freq_lo_hz, fit.freq_hi_hz) == (30e3, 32e3)
    assert "profile likelihood" in fit.uncertainty and "2 repeats" in fit.uncertainty and fit.repeats == 2
    assert set(fit.predictions["grid"]) == {"plan", "fine"} and "f_y" in fit.resonances_hz
    assert data.unreadable_fits == []


# ---- per step ---------------------------------------------------------------------------------------------------

def test_track_and_frames_of_a_step(resumed):
    data = labrig.open_session(resumed)
    steps = data.steps.set_index(["step_id", "attempt"])
    track = data.track(RE_RECORDED)
    frames = int(steps.loc[(RE_RECORDED, 2), "frames"])
    assert len(track) == frames and {"frame", "t_s", "x_mm", "y_mm", "found"} <= set(track.columns)
    assert track["found"].dtype == bool and track["found"].all()
    slope = np.polyfit(track["t_s"], track["x_mm"], 1)[0]
    speed = data.speeds.set_index("step_id").loc[RE_RECORDED, "speed_mm_s"]
    assert slope == pytest.approx(speed, rel=0.2)  # the track is the path the speed was measured on
    seen = [(index, t_s, image.shape) for index, t_s, image in data.frames(RE_RECORDED)]
    assert len(seen) == frames and seen[0][2] == (720, 1280) and seen[0][0] == 0
    assert all(b[1] > a[1] for a, b in zip(seen, seen[1:], strict=False))
    with pytest.raises(SessionError, match="is missing"):  # the voided attempt's video was set aside
        data.frames(RE_RECORDED, attempt=1)
    with pytest.raises(SessionError, match="'r09_0099000Hz' is not in the journal"):
        data.track("r09_0099000Hz")
    with pytest.raises(SessionError, match="is not in the journal"):
        data.frames(RE_RECORDED, attempt=7)


def test_nothing_is_written_when_everything_is_read(resumed, single):
    for folder in (resumed, single):
        before = _tree(folder)
        data = labrig.open_session(folder)
        for name in ("manifest", "robot", "bench", "plan", "invocations", "provenance", "analyses", "steps",
                     "speeds", "curve", "summary", "regions", "predicted_regions", "predictions", "fits"):
            getattr(data, name)
        for step_id in data.steps["step_id"].unique():
            data.track(step_id)
            next(iter(data.frames(step_id)))
        _ = labrig.open_sessions([folder]).frame
        assert _tree(folder) == before


# ---- many sessions ----------------------------------------------------------------------------------------------

def test_open_sessions_one_tidy_frame_and_xarray(resumed, single):
    many = labrig.open_sessions([resumed, single])
    frame = many.frame
    assert list(frame.columns[:4]) == ["robot", "session", "run", "freq_hz"] and len(frame) == 6 + 3
    assert set(frame["session"]) == {resumed.name, single.name} and set(frame["robot"]) == {"60deg"}
    assert len(many.summary) == 6 and len(many) == 2 and many[single.name].path == single
    assert many[0].session_id == resumed.name and list(many) == [many[0], many[1]]


def test_to_xarray_over_session_run_and_frequency(resumed, single):
    pytest.importorskip("xarray", reason="the xarray extra is not installed: pip install -e '.[xarray]'")
    many = labrig.open_sessions([resumed, single])
    frame = many.frame
    data = many.to_xarray()
    assert dict(data.sizes) == {"session": 2, "run": 2, "freq_hz": 3}
    assert np.isnan(data["speed_mm_s"].sel(session=single.name, run=2)).all()
    first = frame[(frame["session"] == resumed.name) & (frame["run"] == 1) & (frame["freq_hz"] == 31e3)]
    assert float(data["speed_mm_s"].sel(session=resumed.name, run=1, freq_hz=31e3)) == first["speed_mm_s"].iloc[0]
    assert list(data["robot"].values) == ["60deg", "60deg"]
    assert dict(labrig.open_session(single).to_xarray().sizes) == {"session": 1, "run": 1, "freq_hz": 3}


def test_to_xarray_without_xarray_says_how_to_install_it(single, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "xarray", None)  # import xarray now raises ImportError
    with pytest.raises(LabrigError, match=r"to_xarray needs xarray.*pip install 'labrig\[xarray\]'"):
        labrig.open_session(single).to_xarray()


def test_open_sessions_of_a_folder_skips_or_raises_on_damage(tmp_path, resumed, single):
    import shutil

    archive = tmp_path / "archive"
    for folder in (resumed, single):
        shutil.copytree(folder, archive / folder.name, symlinks=True)
    assert [d.session_id for d in labrig.open_sessions(archive)] == sorted([resumed.name, single.name])
    (archive / single.name / "speeds.csv").write_text("garbage\n\"unclosed")
    with pytest.raises(SessionError, match="speeds.csv is damaged"):
        labrig.open_sessions(archive)
    kept = labrig.open_sessions(archive, on_error="skip")
    assert [d.session_id for d in kept] == [resumed.name] and "speeds.csv is damaged" in kept.skipped[0].problem
    with pytest.raises(SessionError, match="given twice"):
        labrig.open_sessions([resumed, resumed])
    with pytest.raises(SessionError, match="does not exist"):
        labrig.open_sessions(tmp_path / "nowhere")
    with pytest.raises(LabrigError, match="on_error"):
        labrig.open_sessions(archive, on_error="ignore")  # type: ignore[arg-type]


def test_a_named_reanalysis_is_read_instead_of_the_live_analysis(tmp_path, single):
    import shutil

    from labrig.reanalysis import reanalyze

    copy = tmp_path / single.name
    shutil.copytree(single, copy)
    session = Session.open(copy)
    reanalyze(session, dict(session.manifest.tracking), name="again")
    live, again = labrig.open_session(copy), labrig.open_session(copy, analysis="again")
    assert again.analysis == "again" and again.analyses == ["again"]
    assert np.allclose(live.speeds["speed_mm_s"], again.speeds["speed_mm_s"])  # same videos, same options
    assert len(again.track("r01_0031000Hz")) == len(live.track("r01_0031000Hz"))
    with pytest.raises(SessionError, match=r"has no re-analysis 'nosuch' \(analyses: again\)"):
        labrig.open_session(copy, analysis="nosuch")
    with pytest.raises(SessionError, match="not usable as a folder name"):
        labrig.open_session(copy, analysis="../x")


# ---- the report and `sessions show` read the same numbers -----------------------------------------------------

class _Tables(HTMLParser):
    """The text of every table cell of a page, by table id."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._table: str | None = None
        self._cell: list[str] | None = None
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self._table = dict(attrs).get("id") or f"table-{len(self.tables)}"
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


@pytest.mark.parametrize("which", ["resumed", "single"])
def test_report_numbers_equal_the_api_summary(which, request, tmp_path):
    folder = request.getfixturevalue(which)
    data = labrig.open_session(folder)
    page = _Tables(build_report([folder], out=tmp_path / "report.html").read_text())
    summary = data.summary.set_index("freq_hz")
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", data.session_id)
    regions = {(row[0], row[1]): row for row in page.tables[f"regions-{slug}"][1:]}
    forward = data.regions.forward if data.regions else None
    if forward is None:  # one repeat of 3 points: the curve's own scatter leaves no significant band
        assert which == "single" and regions[("forward", "peak speed (mm/s)")][2] == "—"
    else:
        peak_f = summary["mean_mm_s"].idxmax()
        assert forward.peak_hz == peak_f
        expected = fmt.with_error(summary.loc[peak_f, "mean_mm_s"], summary.loc[peak_f, "sem_mm_s"])
        assert regions[("forward", "peak speed (mm/s)")][2] == expected  # the report's ± is the API's sem_mm_s
        assert regions[("forward", "peak frequency (kHz)")][2].split(" ")[0] == fmt.khz(peak_f)
    residual = summary["mean_mm_s"] - summary["nominal_mm_s"]
    nominal_row = page.tables[f"residuals-{slug}"][1]
    assert nominal_row[1] == str(len(summary))
    assert nominal_row[2] == fmt.signed(residual.mean()) and nominal_row[3] == fmt.number(np.sqrt((residual**2).mean()))
    assert nominal_row[4] == fmt.number(residual.abs().max())
    chi2 = ((residual / summary["sem_mm_s"]) ** 2).mean()
    assert nominal_row[5] == fmt.number(chi2, 1)
    row = page.tables["summary"][1]
    assert row[5] == f"{int(data.steps['in_force'].sum())} / {data.plan.n_steps}"


def test_sessions_show_reads_the_api_summary(resumed, capsys):
    assert run(["sessions", "show", str(resumed)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    summary = labrig.open_session(resumed).summary.set_index("freq_hz")
    peak = summary["mean_mm_s"].idxmax()
    assert f"fastest forward: {summary.loc[peak, 'mean_mm_s']:+.2f} mm/s at {peak / 1e3:g} kHz" in out
    assert "6 of 6 recorded" in out and "analyses │ fit-kappa" in out


# ---- hostile sessions: the same one-line error as the CLI -------------------------------------------------------

def _cli_error(folder: Path, capsys) -> str:  # noqa: ANN001
    assert run(["sessions", "show", str(folder)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines  # one line, no traceback
    return lines[0].removeprefix("error: ")


def _api_error(folder: Path) -> str:
    with pytest.raises(SessionError) as caught:
        data = labrig.open_session(folder)
        data.speeds, data.steps, data.fits  # noqa: B018 - reading is what is tested
    return str(caught.value)


@pytest.mark.parametrize("planted", ["speeds.csv", "tracks/r01_0031000Hz.json", "steps.jsonl", "analyses/evil"])
def test_a_symlinked_file_is_refused_like_the_cli_refuses_it(tmp_path, single, planted, capsys):
    import shutil

    copy = tmp_path / "hostile" / single.name
    shutil.copytree(single, copy)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.txt").write_text("private\n")
    target = copy / planted
    if target.exists():
        target.unlink()
    target.symlink_to(outside / "secret.txt" if not planted.startswith("analyses") else outside)
    message = _api_error(copy)
    assert "symbolic link" in message and message == _cli_error(copy, capsys)
    assert (outside / "secret.txt").read_text() == "private\n"


def test_a_damaged_session_is_refused_like_the_cli_refuses_it(tmp_path, single, capsys):
    import shutil

    copy = tmp_path / single.name
    shutil.copytree(single, copy)
    (copy / "session.json").write_text('{"session_id": "../../etc"}')
    message = _api_error(copy)
    assert "session.json is damaged" in message and message == _cli_error(copy, capsys)
    assert _api_error(tmp_path / "nope") == _cli_error(tmp_path / "nope", capsys)
    os.mkfifo(tmp_path / "fifo")
    assert "is not a folder (a pipe, socket or device)" in _api_error(tmp_path / "fifo")


def test_a_voided_attempt_is_journal_not_damage(resumed, capsys):
    """A resume that set a damaged video aside journals a void line; `sessions check` and every command that opens
    the session took it for an unreadable line (and --repair would have quarantined it, reviving the bad attempt)."""
    before = (resumed / "steps.jsonl").read_bytes()
    assert run(["sessions", "check", str(resumed)]) == 0
    assert "is intact" in capsys.readouterr().out
    assert (resumed / "steps.jsonl").read_bytes() == before


@pytest.mark.parametrize("which", ["resumed", "single"])
def test_peaks_are_the_estimator_of_sessions_show(which, request, capsys):
    import json

    folder = request.getfixturevalue(which)
    peaks = labrig.open_session(folder).peaks
    assert list(peaks.index) == ["forward", "backward"]
    assert list(peaks.columns[:4]) == ["freq_hz", "freq_se_hz", "speed_mm_s", "speed_se_mm_s"]
    assert run(["sessions", "show", str(folder), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    for direction in ("forward", "backward"):
        expected = shown[f"{direction}_peak"]
        if expected is None:
            assert peaks.loc[direction].drop(["method"]).isna().all()
            continue
        for name in ("freq_hz", "freq_se_hz", "speed_mm_s", "speed_se_mm_s"):
            assert peaks.loc[direction, name] == pytest.approx(expected[name], rel=1e-12), (direction, name)
    if which == "resumed":  # two repeats, a clear forward peak near 31 kHz between the grid points
        forward = peaks.loc["forward"]
        assert 30.5e3 < forward["freq_hz"] < 31.5e3 and forward["freq_se_hz"] > 0 and forward["speed_se_mm_s"] > 0
        assert peaks.attrs["se_kind"] == "standard error between 2 repeats"


# ---- export -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_export_writes_the_api_tables(resumed, tmp_path, fmt, capsys):
    if fmt == "parquet":
        pytest.importorskip("pyarrow", reason="the parquet extra is not installed: pip install -e '.[parquet]'")
    before = _tree(resumed)
    out = tmp_path / "store"
    assert run(["export", str(resumed), "--format", fmt, "--out", str(out)]) == 0
    assert f"exported {resumed.name}: 7 files ({fmt})" in " ".join(capsys.readouterr().out.split())
    assert _tree(resumed) == before  # the session is only read
    read = pd.read_parquet if fmt == "parquet" else pd.read_csv
    data = labrig.open_session(resumed)
    speeds = read(out / f"speeds.{fmt}")
    assert set(speeds["session"]) == {resumed.name} and len(speeds) == len(data.speeds)
    assert np.allclose(speeds["speed_mm_s"], data.speeds["speed_mm_s"])
    summary = read(out / f"summary.{fmt}")
    assert np.allclose(summary["sem_mm_s"], data.summary["sem_mm_s"])
    steps = read(out / f"steps.{fmt}")
    assert len(steps) == 7 and steps["in_force"].sum() == 6
    params = read(out / f"fit_params.{fmt}")
    assert list(params["fit"]) == ["fit-kappa"] and params["value"].iloc[0] == pytest.approx(
        data.fits["fit-kappa"].params.loc["kappa", "value"])
    peaks = read(out / f"peaks.{fmt}")
    assert peaks.loc[0, "freq_hz"] == pytest.approx(data.peaks.loc["forward", "freq_hz"])
    assert '"session_id"' in (out / "manifest.json").read_text()


def test_export_refuses_the_session_itself_and_names_a_missing_pyarrow(resumed, tmp_path, monkeypatch, capsys):
    import labrig.data.export

    assert run(["export", str(resumed), "--out", str(resumed / "analyses" / "x")]) == 2
    assert "is inside the session" in capsys.readouterr().err
    assert not (resumed / "analyses" / "x").exists()
    monkeypatch.setattr(labrig.data.export, "have_pyarrow", lambda: False)
    assert run(["export", str(resumed), "--out", str(tmp_path / "x")]) == 2
    assert "needs pyarrow" in " ".join(capsys.readouterr().err.split()) and not (tmp_path / "x").exists()


def _untrusted_reader() -> None:
    pytest.importorskip("labrig.session.untrusted", reason="FIFOs and oversized files are refused by the session "
                        "reader of issue 28 (labrig.session.untrusted), not merged here yet")


@pytest.mark.parametrize("planted", ["steps.jsonl", "speeds.csv", "session.json"])
def test_a_fifo_is_refused_like_the_cli_refuses_it(tmp_path, single, planted, capsys):
    import shutil

    _untrusted_reader()
    copy = tmp_path / single.name
    shutil.copytree(single, copy)
    (copy / planted).unlink()
    os.mkfifo(copy / planted)
    message = _api_error(copy)
    kind = "is not a regular file (a pipe" if planted == "session.json" else "FIFO"
    assert kind in message and message == _cli_error(copy, capsys)


@pytest.mark.parametrize("planted", ["session.json", "speeds.csv"])
def test_a_huge_file_is_refused_before_it_is_read(tmp_path, single, planted, capsys):
    import resource
    import shutil

    _untrusted_reader()
    copy = tmp_path / single.name
    shutil.copytree(single, copy)
    with open(copy / planted, "r+b") as handle:
        handle.truncate(40 * 1024**3)  # a sparse 40 GiB file: reading it whole would exhaust memory
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    message = _api_error(copy)
    assert "more than the" in message and message == _cli_error(copy, capsys)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_before < 200 * 1024  # KiB: nothing slurped


def test_import_labrig_stays_light_and_offers_the_api():
    import subprocess
    import sys

    probe = ("import sys, labrig\nassert 'open_session' in dir(labrig) and 'open_sessions' in dir(labrig)\n"
             "print(sorted(m for m in ('pandas', 'numba', 'cv2', 'matplotlib', 'labrig.data') if m in sys.modules))\n"
             "labrig.open_sessions\nprint('labrig.data' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]" and out[1] == "True"  # nothing heavy until the API is first used
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        labrig.nosuch  # noqa: B018
