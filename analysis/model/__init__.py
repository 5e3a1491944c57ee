"""The paper's dry-friction bristle-bot model in SI units: parameters, resonances, runs and speed sweeps.

Public API (a contract for notebooks, the runner, the report and outside checks):

- `RobotParams(mass, leg_length, theta0, kappa, mu_s, mu_k, g=9.8, damping=0.0)`
- `resonances(p) -> Resonances` (omega_* in rad/s, f_* in Hz), `speed_bound(p, omega)`
- `Drive(amplitude, omega, sign=+1, phase=0.0)`: eta(t) = sign * amplitude * cos(omega t + phase)
- `simulate(p, drive, duration, normal="signed") -> SimulationResult` (reference integrator)
- `sweep(p, freqs_hz, amplitude, duration=2e-3, window=1e-3, normal="signed") -> speeds in m/s`
- `sweep_details(...) -> SweepResult` with per-frequency diagnostics
- `steady_state(p, drive, *, max_duration=0.1, normal="signed") -> SteadyState` (long run, settled or not)
- `steady_sweep(p, freqs_hz, amplitude, *, max_duration=0.1, ...) -> SteadySweep`
All sweeps take `executor=` (any concurrent.futures.Executor); normal is "signed", "abs" or "unilateral".
"""

from labrig.analysis.model.drive import Drive
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.regimes import REGIME_COLOURS, Regime
from labrig.analysis.model.resonances import Resonances, resonances, speed_bound
from labrig.analysis.model.result import Diagnostics, SimulationResult, SwitchEvent
from labrig.analysis.model.simulation import simulate
from labrig.analysis.model.steady import SteadyState, steady_state
from labrig.analysis.model.sweeps import (
                                          DEFAULT_STEPS_PER_CYCLE,
                                          STEPS_PER_CYCLE,
                                          SteadySweep,
                                          SweepResult,
                                          steady_sweep,
                                          sweep,
                                          sweep_details,
)

__all__ = [
    "DEFAULT_STEPS_PER_CYCLE",
    "STEPS_PER_CYCLE",
    "Diagnostics",
    "Drive",
    "REGIME_COLOURS",
    "Regime",
    "Resonances",
    "RobotParams",
    "SimulationResult",
    "SteadyState",
    "SteadySweep",
    "SweepResult",
    "SwitchEvent",
    "resonances",
    "simulate",
    "speed_bound",
    "steady_state",
    "steady_sweep",
    "sweep",
    "sweep_details",
]
