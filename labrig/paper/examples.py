"""The paper's dimensionless examples rerun with labrig's reference integrator (pure computations, no files)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import Drive, RobotParams, SimulationResult, resonances, simulate
from labrig.analysis.model.equilibrium import equilibrium_deflection
from labrig.paper.findings import Findings

#: Length of the example runs (s) and the window of their mean speed, as the model docs state (10-20 s).
EXAMPLE_DURATION_S = 20.0
EXAMPLE_WINDOW_S = 10.0


def simulate_from(p: RobotParams, drive: Drive, duration: float, deflection: float | None = None,
                  normal: str = "signed") -> SimulationResult:
    """A reference run released at rest in stick with leg deflection `deflection` = theta - theta0 (rad).

    None starts at static equilibrium under gravity, labrig's documented default (the paper gives no start).
    """
    return simulate(p, drive, duration, normal, initial_deflection=deflection)


def mean_speed(run: SimulationResult, window: float = EXAMPLE_WINDOW_S) -> float:
    """Body speed over the last `window` seconds of the run, m/s."""
    end = run.duration
    return float((run.x_at(end) - run.x_at(end - window))[0] / window)


def stick_ratio_max(run: SimulationResult) -> float:
    """Largest |friction| / normal force the ground had to supply while the tip stuck (mu_s must exceed it)."""
    stuck = run.regime == 0
    if not stuck.any():
        return math.nan
    normal = np.where(np.abs(run.normal_force) > 0, np.abs(run.normal_force), np.nan)
    return float(np.nanmax(np.abs(run.friction_force[stuck]) / normal[stuck]))


@dataclass(frozen=True)
class DirectionCase:
    """One phase-portrait example: which way it goes, how fast, and when the tip first slips."""

    omega: float
    amplitude: float
    speed: float
    first_slip_s: float | None
    run: SimulationResult


def direction_case(f: Findings, omega: float, deflection: float | None = None) -> DirectionCase:
    ex = f.example
    run = simulate_from(ex.params(), Drive(amplitude=ex.amplitude, omega=omega, sign=-1), EXAMPLE_DURATION_S,
                        deflection)
    return DirectionCase(omega, ex.amplitude, mean_speed(run), run.first_slip_time, run)


def first_slip_after(f: Findings, deflection: float, omega: float, duration: float = 2.0) -> float | None:
    """When the tip first slips for the backward example released from `deflection` (None if within `duration`)."""
    ex = f.example
    run = simulate_from(ex.params(), Drive(amplitude=ex.amplitude, omega=omega, sign=-1), duration, deflection)
    return run.first_slip_time


def deflection_for_stick(f: Findings, target_s: float, samples: int = 33) -> tuple[float, float] | None:
    """The release deflection (rad) whose first slip comes nearest `target_s`, and that time.

    From equilibrium the backward example sticks for 0.8 s; released from the unloaded angle it slips at once.
    Pressing the leg further down than equilibrium before release shortens the stick, so the scan runs from
    twice the equilibrium sag to the unloaded angle. None when no release point sticks at all.
    """
    ex = f.example
    lean = equilibrium_deflection(ex.params())
    best: tuple[float, float] | None = None
    for deflection in np.linspace(2.0 * lean, 0.0, samples):
        t = first_slip_after(f, float(deflection), ex.backward_omega)
        if t is None or t <= 0.0:
            continue
        if best is None or abs(t - target_s) < abs(best[1] - target_s):
            best = (float(deflection), float(t))
    return best


@dataclass(frozen=True)
class SlingCase:
    amplitude: float
    displacement: float  # body x(end) - x(0), m
    speed: float
    first_slip_s: float | None
    stick_ratio: float
    run: SimulationResult


def sling_case(f: Findings, amplitude: float, deflection: float | None = None,
               duration: float = EXAMPLE_DURATION_S) -> SlingCase:
    """The mu_k = 0 example at one amplitude, eta = -A cos(pi t)."""
    p = f.example.params(mu_k=f.sling.mu_k)
    run = simulate_from(p, Drive(amplitude=amplitude, omega=math.pi, sign=-1), duration, deflection)
    moved = float((run.x_at(run.duration) - run.x_at(0.0))[0])
    return SlingCase(amplitude, moved, mean_speed(run, run.duration / 2), run.first_slip_time,
                     stick_ratio_max(run), run)


#: Net travel (m) that counts as a sling rather than a wobble (the example robot's leg is 1 m long).
SLING_MIN_TRAVEL_M = 0.1


def sling_start(f: Findings, amplitude: float, direction: int, samples: int = 12) -> float | None:
    """A release deflection (rad, at rest) from which the mu_k = 0 robot slings in `direction` (+1/-1), or None.

    Static friction only yields when the release sits near the edge of the stick cone (about 35 % beyond or
    short of the equilibrium sag); the scan covers both edges and keeps the longest sling the right way.
    """
    lean = equilibrium_deflection(f.example.params(mu_k=f.sling.mu_k))
    edges = np.concatenate([np.linspace(-0.37, -0.33, samples), np.linspace(0.33, 0.40, samples)])
    best: tuple[float, float] | None = None
    for scale in edges:
        deflection = float(lean * (1.0 + scale))
        try:
            case = sling_case(f, amplitude, deflection, duration=10.0)
        except AnalysisError:
            continue
        travel = direction * case.displacement
        if travel > SLING_MIN_TRAVEL_M and (best is None or travel > best[1]):
            best = (deflection, travel)
    return None if best is None else best[0]


@dataclass(frozen=True)
class ResonanceRun:
    mu_k: float
    omega_yp: float
    omega_yn: float
    omega_yp_exact: float
    omega_yn_exact: float
    omega_y: float
    y_bar_p: float
    y_bar_n: float
    y_min: float
    y_max: float
    breakdown_s: float | None
    run: SimulationResult


def resonance_run(f: Findings, mu_k: float, duration: float = EXAMPLE_DURATION_S) -> ResonanceRun:
    """mu_s = 0, eta = -A cos 18 t: bounded between the slip equilibria, or resonant until the leg stands up."""
    r = f.resonance
    p = f.example.params(mu_s=r.mu_s, mu_k=mu_k)
    drive = Drive(amplitude=r.amplitude, omega=r.omega, sign=-1)
    res = resonances(p)
    run, breakdown = _run_until_breakdown(p, drive, duration)
    y_p = p.leg_length * math.sin(p.theta0 + equilibrium_deflection(p, +1.0))
    y_n = p.leg_length * math.sin(p.theta0 + equilibrium_deflection(p, -1.0))
    return ResonanceRun(mu_k, res.omega_yp, res.omega_yn, res.omega_yp_exact, res.omega_yn_exact, res.omega_y,
                        min(y_p, y_n), max(y_p, y_n), float(run.y.min()), float(run.y.max()), breakdown, run)


def _run_until_breakdown(p: RobotParams, drive: Drive, duration: float) -> tuple[SimulationResult, float | None]:
    """The run to `duration`, or, when the model breaks down, the run up to just before (and the time, to 0.01 s)."""
    try:
        return simulate(p, drive, duration), None
    except AnalysisError:
        pass
    ok, bad = 0.0, duration
    good: SimulationResult | None = None
    while bad - ok > 0.01:
        mid = 0.5 * (ok + bad)
        try:
            good, ok = simulate(p, drive, mid), mid
        except AnalysisError:
            bad = mid
    if good is None:
        raise AnalysisError("the resonance example broke down at once — check the shipped findings")
    return good, bad
