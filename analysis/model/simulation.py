"""One run of the model with full time series, by the accurate event-driven reference integrator."""

from __future__ import annotations

from labrig.analysis.model.drive import Drive
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.result import SimulationResult


def simulate(p: RobotParams, drive: Drive, duration: float, normal: str = "signed",
             sample_dt: float | None = None, initial_deflection: float | None = None) -> SimulationResult:
    """Integrate from rest (tip at x_l = 0) for `duration` seconds, released in stick at the leg deflection
    `initial_deflection` = theta - theta0 (rad; None: static equilibrium, the default the paper leaves unstated).

    `normal="signed"` is the paper's literal friction law (N may go negative, contact stays bilateral);
    `"abs"` uses |N| in both friction laws. `sample_dt` sets the spacing of the returned samples (default
    1/64 of the fastest period); switching times are always included. Raises AnalysisError when the leg
    angle leaves (0, pi/2).
    """
    from labrig.analysis.model.reference import ReferenceIntegrator  # scipy.integrate is slow to import

    return ReferenceIntegrator(p, drive, duration, normal, sample_dt=sample_dt,
                               initial_deflection=initial_deflection).run()
