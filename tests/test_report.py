"""`labrig report` and `labrig fit` on synthetic sessions: the fit, its storage, and the parsed HTML page."""

from __future__ import annotations

import base64
import hashlib
import html
import io
import math
import re
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest
from PIL import Image
from session_factory import make_session

from labrig.cli.main import run
from labrig.errors import SessionError
from labrig.report import build_report, fit_session, load_fits
from labrig.robot import load_robot

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("report")

KAPPA_FACTOR = 0.9
NOMINAL_KAPPA = load_robot("60deg").kappa


class ReportPage(HTMLParser):
    """The parts of a report page the tests look at: images, tables (by id), headings, links and scripts."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.images: list[dict[str, str]] = []
        self.tables: dict[str, list[list[str]]] = {}
        self.headings: list[str] = []
        self.urls: list[str] = []
        self.scripts = 0
        self._table: str | None = None
        self._row: list[str] | None = None
        self._cell: list[str] | None = None
        self._heading: list[str] | None = None
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {k: v or "" for k, v in attrs}
        self.urls += [values[k] for k in ("src", "href") if k in values]
        if tag == "script":
            self.scripts += 1
        elif tag == "img":
            self.images.append(values)
        elif tag == "table":
            self._table = values.get("id", f"table-{len(self.tables)}")
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag in ("h1", "h2", "h3"):
            self._heading = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._row is not None:
            self._row.append(" ".join("".join(self._cell).split()))
            self._cell = None
        elif tag == "tr" and self._row is not None and self._table:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None
        elif tag in ("h1", "h2", "h3") and self._heading is not None:
            self.headings.append(" ".join("".join(self._heading).split()))
            self._heading = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)
        if self._heading is not None:
            self._heading.append(data)

    def table(self, prefix: str) -> list[list[str]]:
        """Rows (header first) of the table whose id starts with `prefix`."""
        matches = [rows for name, rows in self.tables.items() if name.startswith(prefix)]
        assert len(matches) == 1, f"expected one table {prefix}*, found {len(matches)}"
        return matches[0]


def decode_image(src: str) -> tuple[str, tuple[int, int]]:
    """Decode an embedded data-URI image fully; return its kind and pixel size (SVG: its declared size)."""
    match = re.fullmatch(r"data:(image/png|image/svg\+xml);base64,([A-Za-z0-9+/=]+)", src)
    assert match, f"image is not an embedded PNG/SVG: {src[:60]}"
    data = base64.b64decode(match.group(2), validate=True)
    if match.group(1) == "image/png":
        with Image.open(io.BytesIO(data)) as image:
            image.load()
            return "png", image.size
    root = ET.fromstring(data)
    assert root.tag.endswith("svg") and len(list(root.iter())) > 100
    return "svg", (int(float(root.get("width").rstrip("pt"))), int(float(root.get("height").rstrip("pt"))))


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("sessions")
    s60 = make_session(root, "60deg", kappa_factor=KAPPA_FACTOR, freq_shift_hz=200.0,
                       lost=((2, 50e3),), warned=((1, 30e3),), seed=1)
    s45 = make_session(root, "45deg", kappa_factor=1.0, freq_shift_hz=200.0, seed=2)
    raw = {p: digest(p) for p in [s60.path / "steps.jsonl", s60.path / "speeds.csv", s60.path / "predictions.csv"]
           + sorted((s60.path / "tracks").iterdir())}
    fitted = fit_session(s60, ["kappa"], command="labrig fit (test)")
    return {"s60": s60, "s45": s45, "fit": fitted, "raw": raw}


def test_fit_recovers_the_simulated_robots_kappa_within_5_percent(sessions: dict) -> None:
    result = sessions["fit"].result
    true_kappa = KAPPA_FACTOR * NOMINAL_KAPPA
    assert result.kappa == pytest.approx(true_kappa, rel=0.05)
    assert result.kappa_err is not None and 0 < result.kappa_err < 0.05 * result.kappa
    assert result.kappa_nominal == NOMINAL_KAPPA and result.fitted == ["kappa"]
    peaks = {(r.feature, r.quantity): r for r in sessions["fit"].peaks}
    assert abs(peaks[("forward", "peak frequency")].residual) <= 1e3  # the fitted model peaks where the robot does


def test_fit_is_a_new_analysis_and_leaves_raw_data_alone(sessions: dict) -> None:
    s60 = sessions["s60"]
    folder = s60.path / "analyses" / "fit-kappa"
    assert (folder / "fit.json").is_file() and (folder / "predictions.csv").is_file()
    assert {p: digest(p) for p in sessions["raw"]} == sessions["raw"]
    [(stored, table)] = load_fits(s60)
    assert stored.name == "fit-kappa" and stored.session_id == s60.manifest.session_id
    assert set(table["grid"]) == {"plan", "fine"} and table["speed_mm_s"].notna().all()
    assert stored.resonances_hz["f_y"] < stored.nominal_resonances_hz["f_y"]  # lower kappa, lower resonances
    assert stored.provenance.labrig_version and stored.command == "labrig fit (test)"


def test_amplitude_per_volt_is_fitted_when_asked(sessions: dict, tmp_path: Path) -> None:
    stored = fit_session(sessions["s45"], ["kappa", "amplitude"], freq_range=(15e3, 40e3), name="fit-both")
    result = stored.result
    assert result.fitted == ["kappa", "amplitude"] and result.freq_lo_hz == 15e3 and result.freq_hi_hz == 40e3
    assert result.kappa == pytest.approx(NOMINAL_KAPPA, rel=0.05)
    # The simulated robot's speeds are 0.9 x the model's: a smaller drive amplitude explains them.
    assert stored.amplitude_per_volt_m < stored.nominal_amplitude_per_volt_m
    assert stored.amplitude_per_volt_err_m is not None and stored.amplitude_per_volt_err_m > 0
    (sessions["s45"].path / "analyses" / "fit-both" / "fit.json").unlink()  # keep the 45deg report fit-free


@pytest.mark.slow
def test_single_session_report(sessions: dict, tmp_path: Path) -> None:
    s60 = sessions["s60"]
    out = build_report([s60], out=tmp_path / "one.html")
    page = ReportPage(out.read_text(encoding="utf-8"))
    assert page.scripts == 0
    assert all(url.startswith("data:") for url in page.urls), "the page must not reference outside files or URLs"
    kinds = [decode_image(img["src"])[0] for img in page.images]
    assert kinds == ["svg", "png", "png", "png"]  # speed plot, then one path mosaic per repeat
    assert all(img.get("alt") for img in page.images)

    regions = page.table("regions-")
    assert regions[0][:5] == ["feature", "quantity", "measured", "predicted (nominal, 2-ms transient)", "residual"]
    assert "predicted (fit-kappa)" in regions[0]
    rows = {(r[0], r[1]): r for r in regions[1:]}
    forward_peak = rows[("forward", "peak frequency (kHz)")]
    assert float(forward_peak[3]) == pytest.approx(35.0)  # the nominal 60deg robot peaks near 35 kHz
    assert float(forward_peak[2].split("±")[0]) < float(forward_peak[3])  # the softer robot peaks lower
    assert {("gap", "lower bound (kHz)"), ("backward", "peak speed (mm/s)")} <= set(rows)

    residual_models = [r[0] for r in page.table("residuals-")[1:]]
    assert residual_models == ["nominal model", "fit-kappa"]
    fits = page.table("fits-")
    assert fits[1][0] == "fit-kappa" and "±" in fits[1][2]
    resonance_names = [r[0] for r in page.table("resonances-")[1:]]
    assert resonance_names[:4] == ["f_theta", "f_y", "f_yp", "f_yn"]

    flags = {r[0]: r for r in page.table("flags-")[1:]}
    assert flags["r02_0050000Hz"][3] == "lost" and "dot lost" in flags["r02_0050000Hz"][4]
    assert flags["r01_0030000Hz"][3] == "warn"

    provenance = dict(row for row in page.table("provenance-")[1:])
    assert provenance["session"] == s60.manifest.session_id and provenance["status"] == "complete"
    assert "Agilent" in provenance["instrument: generator"]
    assert page.table("invocations-")[1][0].startswith("labrig run-sweep")
    model = dict(row for row in page.table("model-")[1:])
    assert model["κ (N·m/rad)"] == "25.58" and model["θ0 (rad)"].endswith("(60.0°)")


@pytest.mark.slow
def test_report_of_45_and_60_deg_shows_the_forward_peak_moving_with_the_leg_angle(sessions: dict,
                                                                                   tmp_path: Path) -> None:
    out = build_report([sessions["s45"], sessions["s60"]], out=tmp_path / "both.html")
    page = ReportPage(out.read_text(encoding="utf-8"))
    summary = {row[0]: row for row in page.table("summary")[1:]}
    header = page.table("summary")[0]
    measured = header.index("forward peak measured (kHz)")
    predicted = header.index("forward peak predicted (kHz)")
    assert float(summary["45deg"][measured]) + 5 < float(summary["60deg"][measured])
    assert float(summary["45deg"][predicted]) + 5 < float(summary["60deg"][predicted])
    assert summary["45deg"][2] == "45.0" and summary["60deg"][2] == "60.0"
    assert page.headings[0] == "labrig report: 45deg vs 60deg"
    assert [h.split()[0] for h in page.headings if h.endswith("status complete)")] == ["45deg", "60deg"]
    assert [decode_image(i["src"])[0] for i in page.images].count("svg") == 3  # comparison + one per session
    assert [img["alt"] for img in page.images][0] == "speed against frequency, all sessions"


def test_an_unreadable_fit_is_named_not_hidden(sessions: dict, tmp_path: Path) -> None:
    damaged = sessions["s45"].analysis_root("fit-old")
    damaged.mkdir(parents=True)
    (damaged / "fit.json").write_text('{"name": "fit-old"}', encoding="utf-8")
    text = build_report([sessions["s45"]], out=tmp_path / "r.html").read_text(encoding="utf-8")
    assert "Not shown: fit(s) fit-old could not be read" in text
    (damaged / "fit.json").unlink()


def test_report_of_a_session_without_any_step(tmp_path: Path) -> None:
    session = make_session(tmp_path, "60deg", record_steps=False, start_hz=20e3, stop_hz=50e3)
    page = ReportPage(build_report([session]).read_text(encoding="utf-8"))
    assert (session.path / "report.html").is_file()
    peak = {(r[0], r[1]): r for r in page.table("regions-")[1:]}[("forward", "peak frequency (kHz)")]
    assert peak[2] == "—" and peak[3] != "—"
    assert [decode_image(i["src"])[0] for i in page.images] == ["svg"]


def test_cli_report_and_fit(sessions: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    s45 = sessions["s45"].path
    assert run(["fit", str(s45), "--range", "15k:45k"]) == 0
    assert "forward peak: measured" in capsys.readouterr().out
    assert (s45 / "analyses" / "fit-kappa-15k-45k" / "fit.json").is_file()
    out = tmp_path / "cli.html"
    assert run(["report", str(s45), "--out", str(out), "--figures", str(tmp_path / "f")]) == 0
    page = ReportPage(out.read_text())
    assert "fit-kappa-15k-45k" in [r[0] for r in page.table("fits-")[1:]]
    exported = sorted(p.name for p in (tmp_path / "f").iterdir())
    assert f"{s45.name}-speed.svg" in exported and f"{s45.name}-paths-r01.png" in exported
    assert len(exported) == 2 * len(page.images)
    for path in (tmp_path / "f").iterdir():
        kind = "image/png" if path.suffix == ".png" else "image/svg+xml"
        decode_image(f"data:{kind};base64," + base64.b64encode(path.read_bytes()).decode())
    (s45 / "analyses" / "fit-kappa-15k-45k" / "fit.json").unlink()


def test_fit_refuses_to_write_into_another_kind_of_analysis(sessions: dict) -> None:
    other = sessions["s45"].analysis_root("retracked")
    (other / "tracks").mkdir(parents=True)
    with pytest.raises(SessionError, match="already exists and is not a fit"):
        fit_session(sessions["s45"], name="retracked")
    assert not (other / "fit.json").exists()


@pytest.mark.parametrize("argv, words", [
    (["fit", "{s}", "--param", "mass"], "cannot fit mass"),
    (["fit", "{s}", "--range", "50k"], "is not LO:HI"),
    (["fit", "{s}", "--range", "50k:20k"], "is empty"),
    (["fit", "{s}", "--range", "200k:300k"], "no measured frequency"),
    (["report", "{tmp}"], "is not a labrig session"),
    (["report", "{s}", "{s}"], "the same session is given twice"),
])
def test_cli_user_errors_are_one_line(sessions: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      argv: list[str], words: str) -> None:
    args = [a.format(s=sessions["s45"].path, tmp=tmp_path) for a in argv]
    assert run(args) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_one_repeat_report_says_what_its_errors_are_and_never_shows_pm_zero(tmp_path: Path) -> None:
    session = make_session(tmp_path / "one", "60deg", kappa_factor=KAPPA_FACTOR, repeats=1, seed=4)
    fit_session(session, ["kappa"], command="labrig fit (test)")
    fit_session(session, ["kappa"], freq_range=(20e3, 50e3), command="labrig fit --range (test)")
    html = build_report([session]).read_text()
    import re

    assert not re.search(r"± 0\.0*(?![0-9])", html), "an error printed as zero"  # '± 0.004' is fine, '± 0.00' not
    page = ReportPage(html)
    assert "1 repeat; bars: tracking-only SE" in html
    assert "point-to-point scatter (1 repeat" in html  # what the measured ± of the regions table are
    summary = page.tables["summary"]
    kappa_cell = summary[1][summary[0].index("κ fitted (N·m/rad, ± 1σ; which fit)")]
    assert "(fit-kappa, 10–100 kHz)" in kappa_cell  # the whole-range fit, named, not the newest (ranged) one
    regions = page.tables[f"regions-{session.manifest.session_id}"]
    backward_peak = next(r for r in regions if r[0] == "backward" and r[1].startswith("peak frequency"))
    assert backward_peak[-2] == "outside the fit's range"  # 76 kHz is not compared with the 20–50 kHz fit
    from labrig.report.session_view import load_view

    labels = [fit.curve.label for fit in load_view(session).fits]  # the plot legend's text for each fit
    assert any(label.endswith("fitted 20–50 kHz") for label in labels)
    assert any(label.endswith("fitted 10–100 kHz") for label in labels)


def test_an_error_below_the_printed_precision_is_never_shown_as_zero() -> None:
    from labrig.report import format as fmt

    assert fmt.with_error(23.01, 5e-4) == "23.01 ± <0.01"
    assert fmt.with_error(23.01, 0.5) == "23.01 ± 0.50"
    assert fmt.with_error(24.515, 0.0004, 3) == "24.515 ± <0.001"
    assert fmt.with_error(23.01, None) == fmt.with_error(23.01, 0.0) == "23.01"


def test_report_steady_shows_the_steady_curve_beside_the_transient_and_says_which_each_residual_uses(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 10: `labrig report --steady` computes the nominal steady state once and stores it as a derived
    table; every later report shows it, labelled, and the residual table names the curve of each row."""
    session = make_session(tmp_path, "60deg", start_hz=30e3, stop_hz=40e3, step_hz=2e3, repeats=2, record_s=0.5)
    raw = {p: digest(p) for p in [session.path / "steps.jsonl", session.path / "speeds.csv",
                                  session.path / "predictions.csv"]}
    before = ReportPage(build_report([session], out=tmp_path / "before.html").read_text(encoding="utf-8"))
    assert [r[-1] for r in before.table("residuals-")[1:]] == ["paper's 2-ms transient"]
    assert not (session.path / "predictions-steady.csv").exists()

    assert run(["report", str(session.path), "--steady", "--out", str(tmp_path / "steady.html")]) == 0
    assert "predictions-steady.csv" in capsys.readouterr().out
    stored = pd.read_csv(session.path / "predictions-steady.csv")
    assert set(stored["grid"]) == {"plan", "fine"} and set(stored["status"]) <= {"steady", "breakdown", "unsettled"}
    plan_rows = stored[stored["grid"] == "plan"].set_index("freq_hz")
    # 35 kHz is the undamped forward resonance: the steady state breaks down; 30 kHz settles
    assert plan_rows.loc[30e3, "status"] == "steady" and math.isfinite(plan_rows.loc[30e3, "speed_mm_s"])
    assert (stored.loc[stored["status"] != "steady", "speed_mm_s"].isna()).all()
    assert {p: digest(p) for p in raw} == raw  # raw data and the transient predictions are untouched

    again = build_report([session], out=tmp_path / "again.html").read_text(encoding="utf-8")  # no recomputation
    page = ReportPage(again)
    rows = page.table("residuals-")[1:]
    assert [(r[0], r[-1]) for r in rows] == [("nominal model", "paper's 2-ms transient"),
                                             ("nominal model", "steady state")]
    assert rows[0][3] != rows[1][3]  # different curves, different RMS
    text = html.unescape(again)
    assert "steady state (dashed" in text and "paper's 2-ms transient (solid)" in text
    assert "without a steady speed" in text or (plan_rows["status"] == "steady").all()
    svg = base64.b64decode(page.images[0]["src"].split(",", 1)[1]).decode("utf-8")
    assert "steady state (100-ms runs)" in svg and "paper's 2-ms transient" in svg  # legend (text comments)


def test_a_damaged_steady_prediction_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = make_session(tmp_path, "60deg", start_hz=30e3, stop_hz=34e3, step_hz=2e3, repeats=1, record_s=0.5)
    (session.path / "predictions-steady.csv").write_text("freq_hz,oops\n1,2\n", encoding="utf-8")
    assert run(["report", str(session.path), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "predictions-steady.csv" in err and "--steady" in err and "Traceback" not in err
