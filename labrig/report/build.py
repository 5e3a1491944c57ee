"""`labrig report`: one self-contained HTML page for one session or a comparison of several.

Figures are embedded as data URIs (speed plots as SVG, path mosaics as PNG), so the page needs no other
file, no script and no network; `figures_dir` also receives every figure as PNG and SVG.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from matplotlib.figure import Figure

from labrig import __version__
from labrig.analysis.compare import ComparisonRow, CurveResiduals
from labrig.analysis.plots import figure_bytes, measured_label, path_mosaic, speed_figure
from labrig.atomic import write_bytes_atomic, write_text_atomic
from labrig.data.session import SessionData
from labrig.errors import SessionError
from labrig.report import format as fmt
from labrig.report.html import esc, figure, key_values, page, table
from labrig.report.session_fit import StoredFit, curve_label
from labrig.report.session_view import SessionView, load_view
from labrig.session.manifest import utc_now
from labrig.session.store import Session
from labrig.units import plural

REPORT_FILE = "report.html"
_MIME = {"svg": "image/svg+xml", "png": "image/png"}


@dataclass(frozen=True)
class _Figure:
    """A figure of the page: how it is named, embedded and captioned."""

    name: str
    fig: Figure
    embed: Literal["svg", "png"]
    caption: str
    alt: str
    _encoded: dict[str, bytes] = field(default_factory=dict, compare=False, repr=False)

    def data(self, fmt_name: Literal["png", "svg"]) -> bytes:
        """The figure as PNG or SVG, rendered once per format."""
        if fmt_name not in self._encoded:
            self._encoded[fmt_name] = figure_bytes(self.fig, fmt_name)
        return self._encoded[fmt_name]


def default_report_path(sessions: Sequence[Session | SessionData]) -> Path:
    """One session: `<session>/report.html`; several: `report.html` in the current folder."""
    return sessions[0].path / REPORT_FILE if len(sessions) == 1 else Path(REPORT_FILE)


def build_report(sessions: Sequence[Session | SessionData | Path | str], out: Path | None = None,
                 figures_dir: Path | None = None) -> Path:
    """Write the HTML report of `sessions` to `out` (and every figure to `figures_dir`); return the page's path."""
    if not sessions:
        raise SessionError("no session given", "name at least one session folder (see labrig sessions list)")
    opened = [_data(s) for s in sessions]
    ids = [s.session_id for s in opened]
    if len(set(ids)) != len(ids):
        raise SessionError("the same session is given twice", "name each session once")
    views = [load_view(s) for s in opened]
    labels = _labels(views)
    figures: list[_Figure] = []
    body = [_header(views, labels), _summary(views, labels)]
    if len(views) > 1:
        series = [v.series(label) for v, label in zip(views, labels, strict=True)]
        comparison = _Figure("comparison-speed", speed_figure(series, title="Speed against frequency"),
                             "svg", "Speed against frequency of every session: mean with error bars as the legend "
                                    "states (std between repeats, or tracking-only SE for one repeat), "
                                    "nominal model: the paper's 2-ms transient (solid), its steady state and "
                                    "fitted models (dashed, where computed), resonances (dotted); below, "
                                    "measured − nominal 2-ms transient.",
                             "speed against frequency, all sessions")
        figures.append(comparison)
        body.append(_figure_html(comparison))
    for view, label in zip(views, labels, strict=True):
        section, section_figures = _session_section(view, label)
        figures += section_figures
        body.append(section)
    title = "labrig report: " + " vs ".join(labels)
    out = Path(out) if out is not None else default_report_path(opened)
    if out.is_dir():  # --out FOLDER: the report goes inside it
        out = out / REPORT_FILE
    html = page(title, "\n".join(body))
    try:
        write_text_atomic(out, html)
        if figures_dir is not None:
            _export(figures, Path(figures_dir))
    except OSError as exc:
        in_figures = figures_dir is not None and str(exc.filename or "").startswith(str(figures_dir))
        where = figures_dir if in_figures else out
        raise SessionError(f"cannot write the report to {where} ({exc.strerror})",
                           "pass a writable --out / --figures path") from None
    return out


def _data(session: Session | SessionData | Path | str) -> SessionData:
    """The session read through the notebook API (one implementation of every statistic the page shows)."""
    if isinstance(session, SessionData):
        return session
    return SessionData(session if isinstance(session, Session) else Session.open(Path(session)))


# ---- page parts -------------------------------------------------------------------------------------------------

def _header(views: Sequence[SessionView], labels: Sequence[str]) -> str:
    what = "session " + views[0].session_id if len(views) == 1 else f"{len(views)} sessions"
    return (f"<h1>labrig report: {esc(' vs '.join(labels))}</h1>"
            f'<p class="muted">{esc(what)} · generated {esc(utc_now().strftime("%Y-%m-%d %H:%M:%S UTC"))} '
            f"by labrig {esc(__version__)}</p>")


def _summary(views: Sequence[SessionView], labels: Sequence[str]) -> str:
    rows = []
    for view, label in zip(views, labels, strict=True):
        meas, pred = view.measured_regions, view.predicted_regions
        rows.append([
            label, view.session_id, (f"{math.degrees(view.profile.params.theta0):.1f}", "num"),
            (fmt.sig(view.profile.params.kappa), "num"), (_summary_kappa(view), "num"),
            (f"{len(view.steps)} / {view.steps_planned}", "num"),
            (fmt.khz(meas.forward.peak_hz if meas and meas.forward else None), "num"),
            (fmt.khz(pred.forward.peak_hz if pred.forward else None), "num"),
            (fmt.khz(meas.backward.peak_hz if meas and meas.backward else None), "num"),
            (fmt.khz(pred.backward.peak_hz if pred.backward else None), "num"),
        ])
    headers = ["robot", "session", "θ0 (°)", "κ nominal (N·m/rad)", "κ fitted (N·m/rad, ± 1σ; which fit)", "steps",
               "forward peak measured (kHz)", "forward peak predicted (kHz)", "backward peak measured (kHz)",
               "backward peak predicted (kHz)"]
    note = ('<p class="muted">κ fitted: the newest whole-range fit of the session (else its newest fit), named '
            "in brackets with its frequency range; every fit is listed under “Fitted model”.</p>")
    return "<h2>Summary</h2>" + table(headers, rows, table_id="summary") + note


def _summary_kappa(view: SessionView) -> str:
    """The κ shown in the summary, saying which fit it is: the newest over the whole plan, else the newest."""
    if not view.fits:
        return "—"
    plan = view.manifest.plan
    whole = [f for f in view.fits if f.stored.result.freq_lo_hz <= plan.start_hz + 1e-6
             and f.stored.result.freq_hi_hz >= plan.stop_hz - 1e-6]
    chosen = (whole or view.fits)[-1].stored
    r = chosen.result
    return (f"{fmt.with_error(r.kappa, r.kappa_err, 3)} ({chosen.name}, "
            f"{fmt.khz(r.freq_lo_hz, 0)}–{fmt.khz(r.freq_hi_hz, 0)} kHz)")


def _session_section(view: SessionView, label: str) -> tuple[str, list[_Figure]]:
    sid = view.session_id
    fitted = ", fitted models (dashed, own colours; legend gives each fit's range)" if view.fits else ""
    if view.steady is not None:
        fitted = ", the nominal model's steady state (dashed, labelled “steady state”)" + fitted
    points = measured_label(view.curve) if view.curve is not None else "no measured speed yet"
    speed = _Figure(f"{_slug(sid)}-speed", speed_figure([view.series(label)], title=f"{label}: speed against "
                                                                                     "frequency"),
                    "svg", f"{label}: {points} (points with error bars), nominal model: the paper's 2-ms transient "
                           f"(solid){fitted}, resonances f_θ, f_y, f_y+, f_y− (dotted), measured forward/backward "
                           "regions (shaded); below, measured − nominal model (2-ms transient).",
                    f"speed against frequency, {label}")
    parts = [f'<section id="session-{esc(_slug(sid))}"><h2>{esc(label)} <span class="muted">({esc(sid)}, '
             f"status {esc(view.manifest.status)})</span></h2>", _figure_html(speed)]
    figures = [speed]
    parts.append("<h3>Regions and peaks: measured against predicted</h3>" + _regions_table(view))
    parts.append("<h3>Whole-curve residuals</h3>" + _residuals_table(view))
    if view.fits:
        parts.append("<h3>Fitted model</h3>" + _fits_table(view))
    if view.unreadable_fits:
        parts.append(f'<p class="warn">Not shown: fit(s) {esc(", ".join(view.unreadable_fits))} could not be read '
                     "(damaged, or from an incompatible labrig); run labrig fit again to replace them.</p>")
    parts.append("<h3>Resonances</h3>" + _resonance_table(view))
    paths_html, path_figures = _paths(view, label)
    parts.append(paths_html)
    figures += path_figures
    parts.append("<h3>Model parameters</h3>" + _model_table(view))
    parts.append("<h3>Provenance</h3>" + _provenance(view))
    parts.append("</section>")
    return "\n".join(parts), figures


def _regions_table(view: SessionView) -> str:
    headers = ["feature", "quantity", "measured", "predicted (nominal, 2-ms transient)", "residual"]
    fit_rows = []
    for fit in view.fits:
        headers += [f"predicted ({fit.stored.name})", "residual"]
        fit_rows.append({(r.feature, r.quantity): r for r in fit.stored.peaks})
    rows = []
    for row in view.comparison:
        cells = [row.feature, row.quantity + (" (kHz)" if row.unit == "Hz" else f" ({row.unit})"),
                 (_value(row.measured, row.unit, row.measured_err), "num"), (_value(row.predicted, row.unit), "num"),
                 (_residual(row), "num")]
        for fit, by_key in zip(view.fits, fit_rows, strict=True):
            other = by_key.get((row.feature, row.quantity))
            if not _inside_fit(view, row, fit.stored):
                cells += [("outside the fit's range", "muted"), ("—", "num")]
                continue
            cells += [(_value(other.predicted if other else None, row.unit), "num"),
                      (_residual(other) if other else "—", "num")]
        rows.append(cells)
    return table(headers, rows, table_id=f"regions-{_slug(view.session_id)}") + _regions_note(view)


def _regions_note(view: SessionView) -> str:
    """What the ± of the measured column are and how regions are found, for this session's repeats."""
    if view.curve is None:
        return '<p class="muted">No measured speed yet.</p>'
    if view.curve.repeats >= 2:
        basis = (f"against the scatter between {view.curve.repeats} repeats (|mean| &gt; 3 standard errors and "
                 "&gt; 0.5 mm/s)")
        peak = "Peak-frequency ± : spread over bootstrap resamples of the repeats."
    else:
        basis = ("against the point-to-point scatter of the single repeat, at a threshold pure noise passes "
                 "anywhere on the curve with 1 % probability (and &gt; 0.5 mm/s): with one repeat the run-to-run "
                 "scatter is unknown, and the tracking error alone would let noise pass as a band")
        peak = "Peak frequency: no ± (one repeat cannot be resampled)."
    return (f'<p class="muted">Measured ±: {esc(view.curve.sem_kind)}. Regions: frequencies whose mean speed is '
            f"significant {basis} and reaches 15 % of the direction's peak; bounds are the first and last such "
            f"frequency. {peak} Residual = measured − predicted. A range-limited fit is compared only on "
            "features inside its range.</p>")


def _inside_fit(view: SessionView, row: ComparisonRow, fit: StoredFit) -> bool:
    """Whether the measured feature of `row` lies inside the frequency range `fit` was fitted over."""
    lo, hi = fit.result.freq_lo_hz - 1e-6, fit.result.freq_hi_hz + 1e-6
    if row.unit == "Hz":
        return row.measured is None or lo <= row.measured <= hi
    region = view.measured_regions.region(row.feature) if view.measured_regions else None
    return region is None or lo <= region.peak_hz <= hi


def _residuals_table(view: SessionView) -> str:
    rows = [_residual_row("nominal model", view.residuals) + ["paper's 2-ms transient"]]
    if view.steady is not None:
        rows.append(_residual_row("nominal model", view.steady.residuals) + ["steady state"])
    rows += [_residual_row(fit.stored.name, fit.residuals) + [curve_label(fit.stored.result)] for fit in view.fits]
    return table(["model", "frequencies", "bias (mm/s)", "RMS (mm/s)", "largest |residual| (mm/s)",
                  "χ² / point", "model curve"], rows, table_id=f"residuals-{_slug(view.session_id)}") + \
        _residuals_note(view)


def _residuals_note(view: SessionView) -> str:
    """Which curve the residuals use, and how to get the steady-state one when it is missing."""
    if view.steady is None:
        steady = ("The nominal model's steady state was not computed for this session: "
                  "<code>labrig report SESSION --steady</code> adds it.")
    else:
        n = view.steady.unsteady
        skipped = (f" {n} plan frequenc{'y' if n == 1 else 'ies'} without a steady speed (breakdown or "
                   f"unsettled) {'is' if n == 1 else 'are'} left out of its row." if n else "")
        steady = (f"The steady-state row compares with the nominal model run until it settles "
                  f"(up to {view.steady.max_duration_s * 1e3:g} ms per frequency).{skipped}")
    return ('<p class="muted">Residual = measured − predicted at the plan\'s frequencies; “model curve” says '
            "which prediction each row uses: the paper's 2-ms transient (runs from rest, speed over the last "
            f"1 ms) or the steady state. The plot's lower panel uses the nominal 2-ms transient. {steady}</p>")


def _residual_row(name: str, res: CurveResiduals | None) -> list:
    if res is None:
        return [name, ("0", "num"), "—", "—", "—", "—"]
    return [name, (str(res.n), "num"), (fmt.signed(res.bias_mm_s), "num"), (fmt.number(res.rms_mm_s), "num"),
            (fmt.number(res.max_abs_mm_s), "num"), (fmt.number(res.chi2_reduced, 1), "num")]


def _fits_table(view: SessionView) -> str:
    rows = []
    for fit in view.fits:
        s, r = fit.stored, fit.stored.result
        rejected = r.model_form_rejected
        amp = (fmt.with_error(s.amplitude_per_volt_m * 1e12, (s.amplitude_per_volt_err_m or 0) * 1e12, 3)
               if "amplitude" in r.fitted else f"{s.nominal_amplitude_per_volt_m * 1e12:.4g} (fixed)")
        kappa = fmt.with_error(r.kappa, r.kappa_err, 3)
        if rejected:  # no precise-looking ± beside a form that does not fit
            kappa = f"{fmt.sig(r.kappa)} (no ±: model form does not fit)"
            if "amplitude" in r.fitted:
                amp = f"{fmt.sig(s.amplitude_per_volt_m * 1e12)} (no ±: model form does not fit)"
        verdict = f"; {r.verdict}" if r.p_value is not None else ""
        rows.append([s.name, f"{', '.join(r.fitted)} ({curve_label(r)}; ± {r.uncertainty_note}{verdict})",
                     (kappa, "num"),
                     (fmt.percent(r.kappa_ratio - 1), "num"), (amp, "num"),
                     (f"{fmt.khz(r.freq_lo_hz, 1)}–{fmt.khz(r.freq_hi_hz, 1)}", "num"),
                     (f"{r.chi2:.1f} / {r.dof}", "num"), (fmt.number(r.error_scale), "num"),
                     (str(r.evaluations), "num"), s.created_utc.strftime("%Y-%m-%d %H:%M:%S UTC")])
    note = ('<p class="muted">Least squares of the mean speeds (weights from the scatter pooled over the repeats '
            "plus the model's own scatter with several repeats, equal with one). Each fit states what its ± is: a "
            "profile-likelihood interval, or the residual scatter with one repeat (docs/model.md, “Fits”); errors "
            "are scaled by √(χ²/dof) when the model misses the data by more than their scatter (the “error "
            "scale”). They are statistical: where the goodness of fit says the model form does not fit, the fit "
            "shows no ± at all, since a model that is wrong in kind biases the fit by more than any ± shows.</p>")
    return table(["analysis", "fitted", "κ (N·m/rad)", "κ vs nominal", "amplitude per volt (pm/V)",
                  "range (kHz)", "χ² / dof", "error scale", "model sweeps", "created"], rows,
                 table_id=f"fits-{_slug(view.session_id)}") + note


def _resonance_table(view: SessionView) -> str:
    names = ["f_theta", "f_y", "f_yp", "f_yn", "f_yp_exact", "f_yn_exact"]
    headers = ["resonance", "nominal (kHz)"] + [f"{fit.stored.name} (kHz)" for fit in view.fits]
    rows = [[name, (fmt.khz(view.resonances_hz.get(name), 3), "num")]
            + [(fmt.khz(fit.stored.resonances_hz.get(name), 3), "num") for fit in view.fits] for name in names]
    return table(headers, rows, table_id=f"resonances-{_slug(view.session_id)}")


def _paths(view: SessionView, label: str) -> tuple[str, list[_Figure]]:
    figures = []
    html = ["<h3>Tracked paths</h3>",
            '<p class="muted">Each cell is one step\'s tracked dot path, all cells to one scale (see the bar; dot = '
            "first frame), framed green (ok), orange (warnings) or red (lost), with its speed or flags.</p>"]
    for run in sorted({s.run for s in view.steps}):
        thumbs = [s.thumb for s in view.steps if s.run == run]
        fig = _Figure(f"{_slug(view.session_id)}-paths-r{run:02d}", path_mosaic(thumbs, title=f"repeat {run}"),
                      "png", f"{label}, repeat {run}: tracked path of each step.", f"tracked paths, repeat {run}")
        figures.append(fig)
        html.append(_figure_html(fig))
    flagged = [s for s in view.steps if s.thumb.quality != "ok"]
    counts = {q: sum(s.thumb.quality == q for s in view.steps) for q in ("ok", "warn", "lost")}
    html.append(f"<p>{counts['ok']} ok, {counts['warn']} with warnings, {counts['lost']} lost.</p>")
    if flagged:
        rows = [[s.step_id, (str(s.run), "num"), (fmt.khz(s.freq_hz), "num"),
                 (s.thumb.quality, "bad" if s.thumb.quality == "lost" else "warn"), "; ".join(s.thumb.flags)]
                for s in flagged]
        html.append(table(["step", "repeat", "frequency (kHz)", "quality", "flags"], rows,
                          table_id=f"flags-{_slug(view.session_id)}"))
    return "\n".join(html), figures


def _model_table(view: SessionView) -> str:
    params = view.profile.params
    plan = view.manifest.plan
    pairs: list[tuple[str, object]] = [
        ("robot profile", view.manifest.robot_name),
        ("mass m (kg)", fmt.sig(params.mass)), ("leg length R (m)", fmt.sig(params.leg_length)),
        ("θ0 (rad)", f"{fmt.sig(params.theta0)} ({math.degrees(params.theta0):.1f}°)"),
        ("κ (N·m/rad)", fmt.sig(params.kappa)), ("μs", fmt.sig(params.mu_s)), ("μk", fmt.sig(params.mu_k)),
        ("g (m/s²)", fmt.sig(params.g)), ("damping ζ (N·m·s/rad)", fmt.sig(params.damping)),
        ("drive amplitude per volt (m/V)", fmt.sig(view.profile.amplitude_for(1.0))),
        (f"drive amplitude at {plan.volts:g} V (m)", fmt.sig(view.profile.amplitude_for(plan.volts))),
    ]
    shown = set(type(params).model_fields) | {"drive_amplitude_per_volt", "provenance", "name"}
    extra = [(f"profile: {k}", v) for k, v in view.manifest.robot.items() if k not in shown]
    html = key_values(pairs + extra, table_id=f"model-{_slug(view.session_id)}")
    if view.manifest.robot.get("provenance"):
        html += (f"<details><summary>Where the profile's values come from</summary>"
                 f'<p class="muted">{esc(view.manifest.robot["provenance"])}</p></details>')
    return html


def _provenance(view: SessionView) -> str:
    m = view.manifest
    plan = m.plan
    pairs: list[tuple[str, object]] = [
        ("session", m.session_id), ("folder", str(view.session.path.resolve())), ("status", m.status),
        ("status detail", m.status_detail), ("created", m.created_utc.isoformat()),
        ("updated", m.updated_utc.isoformat()), ("bench", f"{m.bench.name}: {m.bench.description}"),
        ("plan", f"{plan.start_hz / 1e3:g}–{plan.stop_hz / 1e3:g} kHz in {plan.step_hz / 1e3:g} kHz steps, "
                 f"{plan.volts:g} V, {plural(plan.repeats, 'repeat')}, {plan.order}, settle {plan.settle_s:g} s, "
                 f"record {plan.record_s:g} s"),
        ("camera", f"{m.bench.camera.backend}, {m.bench.camera.fps:g} fps, {m.bench.camera.width}×"
                   f"{m.bench.camera.height}, {m.bench.camera.px_per_mm:g} px/mm, forward {m.bench.camera.forward}"),
    ]
    pairs += [(f"instrument: {k}", v) for k, v in m.instruments.items()]
    if m.bench.sim is not None:
        pairs.append(("simulated reality gap", ", ".join(f"{k}={v}" for k, v in m.bench.sim.model_dump().items())))
    rows = [[inv.command, inv.started_utc.strftime("%Y-%m-%d %H:%M:%S"),
             inv.finished_utc.strftime("%Y-%m-%d %H:%M:%S") if inv.finished_utc else "—", inv.status,
             inv.provenance.labrig_version,
             (inv.provenance.git_commit or "—")[:12] + (" (dirty)" if inv.provenance.git_dirty else ""),
             inv.provenance.python, inv.provenance.host] for inv in m.invocations]
    html = key_values(pairs, table_id=f"provenance-{_slug(view.session_id)}")
    html += table(["command", "started (UTC)", "finished (UTC)", "status", "labrig", "git commit", "python",
                   "host"], rows, table_id=f"invocations-{_slug(view.session_id)}")
    if m.invocations and m.invocations[0].provenance.packages:
        packages = ", ".join(f"{k} {v}" for k, v in m.invocations[0].provenance.packages.items())
        html += f'<p class="muted">Packages: {esc(packages)}</p>'
    return html


# ---- helpers ----------------------------------------------------------------------------------------------------

def _value(value: float | None, unit: str, error: float | None = None) -> str:
    if unit == "Hz":
        if value is None:
            return "—"
        return fmt.with_error(value / 1e3, None if error is None else error / 1e3, 2)
    return fmt.with_error(value, error, 2)


def _residual(row: ComparisonRow) -> str:
    if row.residual is None:
        return "—"
    text = fmt.signed(row.residual / 1e3 if row.unit == "Hz" else row.residual)
    return text + (f" ({fmt.percent(row.relative)})" if row.relative is not None else "")


def _figure_html(item: _Figure) -> str:
    return figure(item.data(item.embed), _MIME[item.embed], item.alt, item.caption, f"fig-{item.name}")


def _export(figures: Sequence[_Figure], folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for item in figures:
        formats: tuple[Literal["png", "svg"], ...] = ("png", "svg")
        for fmt_name in formats:
            write_bytes_atomic(folder / f"{item.name}.{fmt_name}", item.data(fmt_name))


def _labels(views: Sequence[SessionView]) -> list[str]:
    """Robot names, or session ids where two sessions share a robot name."""
    names = [v.label for v in views]
    return [v.session_id if names.count(n) > 1 else n for v, n in zip(views, names, strict=True)]


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-.") or "session"  # no leading dot: no hidden files
