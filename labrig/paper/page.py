"""`labrig paper`: one self-contained HTML page (and optionally a figures folder and docs/paper.md's table)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from labrig.paper import figures
from labrig.paper.findings import Findings
from labrig.paper.reproduction import ROBOTS, Reproduction, Row
from labrig.report import html

_STATUS_CLASS = {"reproduced": "", "reproduced with a stated start": "warn", "differs": "warn",
                 "not reproduced": "bad"}
_INTRO = (
    "Each of the paper's model figures rerun with labrig, and every number the paper prints beside labrig's. "
    "Kim, Hao, Mohazab, Ansari, <i>On the Forward and Backward Motion of Milli-Bristle-Bots</i>. "
    "Where labrig differs, the last column says why; where a figure needs a start the paper does not give, the "
    "start used is stated. Computed by labrig's reference integrator (examples) and fast engine (sweeps).")


def sim_curves(findings: Findings) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The calibrated sim robots' mean speeds on the paper's 1-kHz grid at 75 V (the sim bench's truth)."""
    from labrig.bench_file import load_bench
    from labrig.robot import load_robot
    from labrig.simworld.robot import SimRobot

    gap = load_bench("sim").sim
    assert gap is not None
    freqs = np.arange(10e3, 100e3 + 1, findings.experiment.step_hz)
    out = {}
    for name in ROBOTS:
        prof = load_robot(name)
        robot = SimRobot(prof.params, prof.drive_amplitude_per_volt, gap, prof.name)
        out[name] = freqs, np.array([robot.mean_speed_mm_s(f, findings.experiment.volts) for f in freqs])
    return out


def rows_table(rows: list[Row]) -> str:
    cells = [[row.section, row.item, row.paper, row.labrig, (row.status, _STATUS_CLASS[row.status]), row.why]
             for row in rows]
    return html.table(["section", "item", "paper", "labrig", "status", "why"], cells, table_id="numbers")


def build_page(r: Reproduction, out: Path, figures_dir: Path | None = None,
               progress: Callable[[str], None] | None = None) -> Path:
    """Write the page to `out` (and each figure as PNG into `figures_dir`); returns `out`."""
    say = progress or (lambda _msg: None)
    say("figures")
    curves = sim_curves(r.findings)
    backward = r.stick_case or r.backward
    sling = r.sling_starts.get(-1)
    items = [
        ("fig-backward", "Backward motion, eta = -A cos 10t", figures.phase_portraits(
            backward.run, "eta = -A cos 10t (backward)"),
         "Released at rest from the start that gives the paper's ~0.25 s of stick (see the table)."
         if r.stick_case else "From static equilibrium."),
        ("fig-forward", "Forward motion, eta = -A cos 30t",
         figures.phase_portraits(r.forward.run, "eta = -A cos 30t (forward)"), "From static equilibrium."),
        ("fig-sling-equilibrium", "Sling case A = 0.01 from equilibrium",
         figures.phase_portraits(r.sling_equilibrium[0].run, "mu_k = 0, A = 0.01, from equilibrium"),
         "From equilibrium static friction never yields: the robot only wobbles."),
    ]
    if sling is not None:
        items.append(("fig-sling-backward", "Backward sling, A = 0.001",
                      figures.phase_portraits(sling[1].run, "mu_k = 0, A = 0.001, stated start"),
                      "Released at rest at the deflection given in the table."))
    items += [
        ("fig-resonance", "Resonance pair", figures.resonance_pair(r),
         "mu_s = 0, A = 0.0075, eta = -A cos 18t: bounded for mu_k = 0.14, resonant for mu_k = 0.11."),
        ("fig-sweep", "Theoretical sweep", figures.theory_sweep(r),
         "Both tilt angles, A = 1e-8 m, the paper's 2-ms protocol (a transient, not a steady speed)."),
        ("fig-experiment", "Measured findings", figures.experiment(r, curves),
         "Measured peak positions (dashed) against the model at the effective kappa and the sim robots."),
    ]
    body = [f"<h1>labrig reproduces the paper</h1><p class='muted'>{_INTRO}</p>",
            "<h2>Numbers</h2>", rows_table(r.rows), "<h2>Figures</h2>"]
    for ident, alt, data, caption in items:
        body.append(f"<h3>{html.esc(alt)}</h3>" + html.figure(data, "image/png", alt, caption, ident))
        if figures_dir is not None:
            figures_dir.mkdir(parents=True, exist_ok=True)
            (figures_dir / f"{ident}.png").write_bytes(data)
    body.append(_calibration_section(r, curves))
    from labrig.atomic import write_text_atomic

    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, html.page("labrig paper reproduction", "\n".join(body)))
    return out


def _calibration_section(r: Reproduction, curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> str:
    from labrig.paper.theory import features

    rows = []
    for name in ROBOTS:
        cal = r.calibrations[name]
        measured = r.findings.experiment.robots[name]
        freqs, speeds = curves[name]
        sim = features(freqs, speeds)
        rows.append([name, f"{cal.kappa:.2f} N m/rad ({cal.kappa_factor:.4f}x)",
                     f"{measured.forward_peak_hz / 1e3:.0f} / {sim.forward_peak_hz / 1e3:.0f} kHz",
                     f"{measured.backward_hz / 1e3:.0f} / {sim.backward_peak_hz / 1e3:.0f} kHz",
                     f"{r.findings.experiment.forward_to_backward:g} / {sim.ratio:.1f}"])
    return ("<h2>The sim bench's robots</h2><p>The <code>sim</code> bench's 60deg and 45deg robots are calibrated "
            "to the paper's measured findings (<code>[sim.robots.*]</code> in its bench file): the effective kappa "
            "puts the model's forward peak at the measured frequency, a frequency map above the zero-speed gap "
            "moves the backward peak there, a backward gain sets the ratio. Phenomenological, not physics.</p>"
            + html.table(["robot", "effective kappa", "forward peak paper / sim", "backward paper / sim",
                          "forward/backward paper / sim"], rows, table_id="calibration"))


def markdown(r: Reproduction) -> str:
    """docs/paper.md: the reproduction status of every figure and number, from the same rows as the page."""
    lines = ["# Reproducing the paper: `labrig paper`", "",
             "Generated by `labrig paper --markdown docs/paper.md` (a test checks it is current). `labrig paper` "
             "writes the same table as a self-contained HTML page with the paper's model figures regenerated.", "",
             "| section | item | paper | labrig | status | why |", "|---|---|---|---|---|---|"]
    for row in r.rows:
        cells = [row.section, row.item, row.paper, row.labrig, row.status, row.why]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines += ["", "## The sim bench's calibrated robots", ""]
    for name in ROBOTS:
        cal = r.calibrations[name]
        lines.append(f"- `{name}`: effective kappa {cal.kappa:.2f} N m/rad ({cal.kappa_factor:.4f}x the profile's), "
                     f"frequency map {cal.freq_map_hz}, backward gain {cal.backward_gain:.3f}.")
    lines += ["", "These are phenomenological: they make a `sim` sweep show the paper's measured peaks (31/27 kHz "
              "forward, 75/70 kHz backward, forward about 5x backward), which the model with one kappa cannot.", ""]
    return "\n".join(lines)
