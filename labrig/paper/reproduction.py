"""Everything `labrig paper` shows, computed once: each paper number beside labrig's, with a status and a reason."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from labrig.analysis.model.equilibrium import equilibrium_deflection
from labrig.paper import examples, theory
from labrig.paper.calibration import RobotCalibration, calibrate
from labrig.paper.findings import Findings, load_findings
from labrig.robot import load_robot

if TYPE_CHECKING:
    from labrig.analysis.model.steady import SteadyState

Status = Literal["reproduced", "differs", "not reproduced", "reproduced with a stated start"]
ROBOTS = ("60deg", "45deg")


@dataclass(frozen=True)
class Row:
    """One line of the reproduction table."""

    section: str
    item: str
    paper: str
    labrig: str
    status: Status
    why: str = ""


@dataclass
class Reproduction:
    """The computed runs and sweeps behind the page, and the table rows built from them."""

    findings: Findings
    backward: examples.DirectionCase
    forward: examples.DirectionCase
    stick_start: tuple[float, float] | None
    stick_case: examples.DirectionCase | None
    sling_equilibrium: tuple[examples.SlingCase, examples.SlingCase]
    sling_starts: dict[int, tuple[float, examples.SlingCase] | None]
    resonance: tuple[examples.ResonanceRun, examples.ResonanceRun]
    nominal: dict[str, theory.SweepFeatures]
    stated: dict[str, tuple[theory.SweepFeatures, dict[str, float]]]
    calibrations: dict[str, RobotCalibration]
    steady: dict[str, SteadyState] = field(default_factory=dict)
    rows: list[Row] = field(default_factory=list)


def reproduce(progress: Callable[[str], None] | None = None) -> Reproduction:
    """Run every example and sweep (about half a minute on two cores) and build the table."""
    say = progress or (lambda _msg: None)
    f = load_findings()
    ex = f.example
    say("phase-portrait examples")
    backward = examples.direction_case(f, ex.backward_omega)
    forward = examples.direction_case(f, ex.forward_omega)
    stick_start = examples.deflection_for_stick(f, ex.initial_stick_s)
    stick_case = examples.direction_case(f, ex.backward_omega, stick_start[0]) if stick_start else None
    say("sling examples")
    sling_eq = (examples.sling_case(f, f.sling.forward_amplitude), examples.sling_case(f, f.sling.backward_amplitude))
    sling_starts: dict[int, tuple[float, examples.SlingCase] | None] = {}
    for direction, amplitude in ((+1, f.sling.forward_amplitude), (-1, f.sling.backward_amplitude)):
        deflection = examples.sling_start(f, amplitude, direction)
        sling_starts[direction] = (None if deflection is None else
                                   (deflection, examples.sling_case(f, amplitude, deflection)))
    say("resonance pair")
    resonance = (examples.resonance_run(f, f.resonance.nonresonant.mu_k),
                 examples.resonance_run(f, f.resonance.resonant.mu_k))
    say("theoretical sweeps")
    nominal = {n: theory.model_features(load_robot(n).params, f.sweep.amplitude) for n in ROBOTS}
    stated = {n: theory.stated_kappa_features(f, n) for n in ROBOTS}
    say("effective kappa and sim calibration")
    calibrations = {n: calibrate(f, n) for n in ROBOTS}
    result = Reproduction(f, backward, forward, stick_start, stick_case, sling_eq, sling_starts,
                          resonance, nominal, stated, calibrations)
    result.steady = _steady_states(result)
    result.rows = build_rows(result)
    return result


def _steady_states(r: Reproduction) -> dict[str, SteadyState]:
    """The steady state at each robot's forward peak (`steady_state`)."""
    from labrig.analysis.model import Drive, steady_state
    out: dict[str, SteadyState] = {}
    for name in ROBOTS:
        prof = load_robot(name)
        freq = r.nominal[name].forward_peak_hz
        drive = Drive(amplitude=r.findings.sweep.amplitude, omega=2 * math.pi * freq)
        out[name] = steady_state(prof.params, drive)
    return out


# --- the table ---------------------------------------------------------------------------------------------
def build_rows(r: Reproduction) -> list[Row]:
    return [*_example_rows(r), *_sling_rows(r), *_resonance_rows(r), *_sweep_rows(r), *_experiment_rows(r)]


def _example_rows(r: Reproduction) -> list[Row]:
    ex = r.findings.example
    lean = equilibrium_deflection(ex.params())
    rows = [
        Row("phase portraits", "eta = -A cos 10t: direction", "backward",
            f"backward, {r.backward.speed * 1e3:+.1f} mm/s (10-20 s)",
            "reproduced" if r.backward.speed < 0 else "not reproduced"),
        Row("phase portraits", "eta = -A cos 30t: direction", "forward",
            f"forward, {r.forward.speed * 1e3:+.1f} mm/s (10-20 s)",
            "reproduced" if r.forward.speed > 0 else "not reproduced"),
        Row("phase portraits", "eta = -A cos 30t: slips at once", "immediately",
            f"first slip at {_s(r.forward.first_slip_s)}",
            "reproduced" if r.forward.first_slip_s == 0.0 else "differs"),
    ]
    eq = r.backward.first_slip_s
    if r.stick_start is not None:
        deflection, t = r.stick_start
        rows.append(Row(
            "phase portraits", "eta = -A cos 10t: initial stick", f"about {ex.initial_stick_s:g} s",
            f"{_s(eq)} from equilibrium; {t:.2f} s released at rest from theta0 {math.degrees(deflection):+.2f} deg",
            "reproduced with a stated start",
            f"The paper gives no initial state. From rest at static equilibrium (theta0 {math.degrees(lean):+.2f} "
            f"deg) the tip holds {_s(eq)}; released at rest with the leg pressed to theta0 "
            f"{math.degrees(deflection):+.2f} deg it holds {t:.2f} s, the paper's 'about 0.25 s'."))
    else:
        rows.append(Row("phase portraits", "eta = -A cos 10t: initial stick", f"about {ex.initial_stick_s:g} s",
                        f"{_s(eq)} from equilibrium", "differs", "no release point found that sticks this long"))
    return rows


def _sling_rows(r: Reproduction) -> list[Row]:
    fwd, bwd = r.sling_equilibrium
    mu_s = r.findings.example.mu_s
    why_eq = (f"From equilibrium static friction is never exceeded (max |f|/N = {fwd.stick_ratio:.4f} and "
              f"{bwd.stick_ratio:.5f} against mu_s = {mu_s}): the robot only wobbles, and with mu_k = 0 it can only "
              "move while the tip sticks. The paper's sling needs a start it does not give.")
    rows = [Row("sling (mu_k = 0)", f"A = {fwd.amplitude:g}, from equilibrium", "forward",
                f"{fwd.displacement * 1e3:+.3f} mm in 20 s, never slips", "not reproduced", why_eq),
            Row("sling (mu_k = 0)", f"A = {bwd.amplitude:g}, from equilibrium", "backward",
                f"{bwd.displacement * 1e3:+.4f} mm in 20 s, never slips", "not reproduced", why_eq)]
    lean = equilibrium_deflection(r.findings.example.params(mu_k=r.findings.sling.mu_k))
    for direction, amplitude, expected in ((+1, r.findings.sling.forward_amplitude, "forward"),
                                           (-1, r.findings.sling.backward_amplitude, "backward")):
        found = r.sling_starts.get(direction)
        if found is None:
            rows.append(Row("sling (mu_k = 0)", f"A = {amplitude:g}, any release at rest", expected,
                            f"no release angle at rest gives a {expected} sling", "not reproduced",
                            "Releases at rest across both edges of the stick cone were scanned; every sling found "
                            f"goes the other way. The paper's {expected} case needs a start with motion (or a "
                            "drive phase) it does not state."))
            continue
        deflection, case = found
        rows.append(Row("sling (mu_k = 0)", f"A = {amplitude:g}, released at rest at theta0 "
                        f"{math.degrees(deflection):+.2f} deg (equilibrium {math.degrees(lean):+.2f} deg)", expected,
                        f"{expected}, {case.displacement:+.2f} m in 20 s, tip slips from {_s(case.first_slip_s)}",
                        "reproduced with a stated start",
                        "A start found by scanning release angles near the edge of the stick cone; the paper's own "
                        "start is unknown."))
    return rows


def _resonance_rows(r: Reproduction) -> list[Row]:
    spec = r.findings.resonance
    non, res = r.resonance
    d = spec.digits
    rows = [Row("resonance pair (mu_s = 0)", "omega_y", f"{spec.omega_y:.{d}f}", f"{non.omega_y:.{d}f} rad/s",
                _match(non.omega_y, spec.omega_y, d),
                "Printed without a unit; it is rad/s (f_y = omega_y / 2 pi = "
                f"{non.omega_y / (2 * math.pi):.3f} Hz).")]
    for run, printed in ((non, spec.nonresonant), (res, spec.resonant)):
        for label, value, exact, paper in (("omega_yp", run.omega_yp, run.omega_yp_exact, printed.omega_yp),
                                           ("omega_yn", run.omega_yn, run.omega_yn_exact, printed.omega_yn)):
            rows.append(Row(
                "resonance pair (mu_s = 0)", f"{label}, mu_k = {run.mu_k}", f"{paper:.{d}f} 'Hz'",
                f"{value:.{d}f} rad/s (printed formula); {exact:.{d}f} exact linearisation",
                _match(value, paper, d),
                "The paper prints 'Hz' but the values are rad/s. Its printed formula gives the printed number; the "
                f"exact linearisation of its own slip equation gives {exact:.{d}f} "
                f"({100 * (exact / value - 1):+.2f} %)."))
    rows.append(Row("resonance pair (mu_s = 0)", f"mu_k = {non.mu_k}: response", "non-resonant, bounded",
                    f"y in [{non.y_min:.4f}, {non.y_max:.4f}] m for 20 s, inside the slip equilibria "
                    f"[{non.y_bar_p:.4f}, {non.y_bar_n:.4f}]" if non.breakdown_s is None else
                    f"broke down at {non.breakdown_s:.2f} s",
                    "reproduced" if non.breakdown_s is None else "not reproduced"))
    rows.append(Row("resonance pair (mu_s = 0)", f"mu_k = {res.mu_k}: response", "resonant, growing",
                    f"y grows past the slip equilibria until the leg stands vertical at {res.breakdown_s:.2f} s"
                    if res.breakdown_s is not None else "stayed bounded for 20 s",
                    "reproduced" if res.breakdown_s is not None else "not reproduced",
                    "Undamped, the resonant growth ends when the leg reaches vertical (the model's breakdown)."))
    return rows


def _sweep_rows(r: Reproduction) -> list[Row]:
    rows: list[Row] = []
    for name in ROBOTS:
        stated, freqs = r.stated[name]
        top = max(freqs.values())
        backward = ("no backward band" if math.isnan(stated.backward_peak_hz)
                    else "backward at " + _khz(stated.backward_peak_hz))
        rows.append(Row("theoretical sweep", f"{name}, stated kappa = {r.findings.sweep.stated_kappa} N m/rad",
                        "forward peak near f_y, backward band above it",
                        f"all resonances below {top / 1e3:.1f} kHz; forward peak at the sweep's edge "
                        f"{stated.forward_peak_hz / 1e3:.0f} kHz, {backward}",
                        "not reproduced",
                        "With the stated kappa every resonance lies at 1-3.4 kHz, below the sweep. The supplement's "
                        "sqrt(kappa/(m R^2)) ~ 1.14e5 1/s implies kappa = 25.58 N m/rad (256x), the profiles' value."))
        nominal = r.nominal[name]
        prof = load_robot(name)
        rows.append(Row("theoretical sweep", f"{name}, kappa = {prof.params.kappa:g} N m/rad (2-ms transient)",
                        "forward peak near f_y, weaker backward band at higher frequency",
                        f"forward {_khz(nominal.forward_peak_hz)} ({nominal.forward_peak_mm_s:.1f} mm/s), "
                        f"backward {_khz(nominal.backward_peak_hz)} ({nominal.backward_peak_mm_s:.1f} mm/s)",
                        "reproduced", "The paper's protocol: 2 ms from rest, speed over the last 1 ms."))
        rows.append(_steady_row(r, name))
    lift = max(r.nominal[n].max_lift_m for n in ROBOTS)
    rows.append(Row("theoretical sweep", "max(y - R sin theta0)", f"~{r.findings.sweep.max_lift_m:g} m",
                    f"{lift:.1e} m", "reproduced" if 0.1 < lift / r.findings.sweep.max_lift_m < 10 else "differs",
                    "Order of magnitude, as the paper states it."))
    return rows


def _steady_row(r: Reproduction, name: str) -> Row:
    item = f"{name}, 2-ms transient against the steady state at the forward peak"
    state = r.steady.get(name)
    if state is None:
        return Row("theoretical sweep", item, "(the paper shows only the 2-ms value)",
                   "steady state not computed", "differs",
                   "The 2-ms speed is a transient (docs/model.md).")
    text = (f"steady {state.speed * 1e3:+.1f} mm/s" if state.status == "steady" else
            f"{state.status}" + (f" at {state.breakdown_at * 1e3:.1f} ms" if state.breakdown_at else ""))
    return Row("theoretical sweep", item, "(the paper shows only the 2-ms value)",
               f"2-ms {r.nominal[name].forward_peak_mm_s:+.1f} mm/s; {text}", "differs",
               "Undamped, the paper's 2-ms speed is a transient, not the robot's steady speed.")


def _experiment_rows(r: Reproduction) -> list[Row]:
    rows: list[Row] = []
    exp = r.findings.experiment
    for name in ROBOTS:
        measured = exp.robots[name]
        nominal = r.nominal[name]
        cal = r.calibrations[name]
        rows.append(Row("experiment", f"{name}: forward peak", _khz(measured.forward_peak_hz),
                        f"{_khz(nominal.forward_peak_hz)} with the profile's kappa; {_khz(cal.model.forward_peak_hz)} "
                        f"with the effective kappa {cal.kappa:.2f} N m/rad ({cal.kappa_factor:.3f}x)",
                        "differs",
                        "The profile's kappa is the supplement's; the kappa fitted to the measured peak position is "
                        "the effective leg stiffness of the printed robot."))
        rows.append(Row("experiment", f"{name}: backward motion", _khz(measured.backward_hz),
                        f"{_khz(nominal.backward_peak_hz)} with the profile's kappa; {_khz(cal.model.backward_peak_hz)}"
                        " with the effective kappa", "differs",
                        "No single kappa places both measured features: the model's backward band sits at "
                        f"{cal.model.backward_peak_hz / cal.model.forward_peak_hz:.2f}x the forward peak, the "
                        f"measurement's at {measured.backward_hz / measured.forward_peak_hz:.2f}x."))
        rows.append(Row("experiment", f"{name}: forward / backward speed", f"about {exp.forward_to_backward:g}x",
                        f"{nominal.ratio:.1f}x with the profile's kappa; {cal.model.ratio:.1f}x with the effective",
                        "reproduced" if abs(cal.model.ratio / exp.forward_to_backward - 1) < 0.2 else "differs",
                        "2-ms transient speeds of the model."))
    return rows


def _match(value: float, printed: float, digits: int) -> Status:
    return "reproduced" if round(value, digits) == round(printed, digits) else "differs"


def _s(value: float | None) -> str:
    return "never" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.2f} s"


def _khz(value: float) -> str:
    return "none" if math.isnan(value) else f"{value / 1e3:.2f} kHz"
