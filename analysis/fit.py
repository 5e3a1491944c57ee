"""Effective kappa (and optionally drive amplitude) of the model that best matches a measured speed curve.

Method (weighted least squares, documented in docs/report.md):
- chi²(theta) = sum_i ((mean_i − v_i(theta)) / sem_i)² over the measured frequencies, with sem_i the effective
  standard error of the mean over repeats (`SpeedCurve.sem_mm_s`).
- The search runs in log-parameters relative to the nominal values. A grid over kappa (resonances scale
  with sqrt(kappa), so the grid steps are even in frequency) finds the basin; while the amplitude is also
  fitted, each grid point profiles a linear speed scale in closed form. Bounded Brent (kappa alone) or Nelder–Mead (kappa and amplitude) then
  refines inside the basin.
- Uncertainty: the quadratic (Gauss–Newton) approximation of the profile likelihood, cov = s² (JᵀWJ)⁻¹ with
  J from central differences, where s² = max(1, chi²_min / dof) inflates the errors when the model does not
  describe the data to within their scatter. The 1-sigma interval is the Δchi² = s² contour.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import minimize, minimize_scalar

from labrig.analysis.compare import SpeedCurve
from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import RobotParams

FitParam = Literal["kappa", "amplitude"]
#: A model speed curve: (params, drive amplitude in m, frequencies in Hz) -> speeds in mm/s.
Predictor = Callable[[RobotParams, float, np.ndarray], np.ndarray]


class FitOptions(BaseModel):
    """Search range and resolution of the fit."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kappa_span: tuple[float, float] = Field((0.5, 2.0), description="kappa searched within nominal × this range")
    amplitude_span: tuple[float, float] = Field((0.2, 5.0), description="amplitude within nominal × this range")
    grid_points: int = Field(25, ge=5, le=400, description="kappa grid points that locate the basin")
    rel_step: float = Field(0.01, gt=0, lt=0.2, description="relative step of the finite-difference Jacobian")
    xtol: float = Field(1e-4, gt=0, description="convergence in log-parameter")


class ProfilePoint(BaseModel):
    kappa: float
    chi2: float


class FitResult(BaseModel):
    """Fitted values with 1-sigma uncertainties, next to the nominal ones, and the quality of the fit."""

    fitted: list[FitParam]
    kappa: float
    kappa_err: float | None
    kappa_nominal: float
    amplitude_m: float
    amplitude_err_m: float | None
    amplitude_nominal_m: float
    chi2: float
    dof: int
    error_scale: float = Field(description="sqrt(s²): factor applied to the statistical errors")
    n_points: int
    freq_lo_hz: float
    freq_hi_hz: float
    evaluations: int = Field(description="model sweeps the fit computed")
    at_search_edge: bool = Field(False, description="the best kappa lies at an end of the search range")
    profile: list[ProfilePoint] = Field(default_factory=list, description=(
        "chi² along the kappa grid (with the best linear speed scale when the amplitude is fitted)"))

    @property
    def chi2_reduced(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    @property
    def kappa_ratio(self) -> float:
        return self.kappa / self.kappa_nominal

    def params(self, nominal: RobotParams) -> RobotParams:
        """`nominal` with the fitted kappa."""
        return nominal.model_copy(update={"kappa": self.kappa})


def model_speeds_mm_s(params: RobotParams, amplitude_m: float, freq_hz: np.ndarray) -> np.ndarray:
    """The default predictor: `labrig.analysis.model.sweep` with its default (paper) speed measure, in mm/s."""
    from labrig.analysis.model import sweep

    return np.asarray(sweep(params, np.asarray(freq_hz, dtype=float), amplitude_m), dtype=float) * 1e3


def fit_speed_curve(curve: SpeedCurve, nominal: RobotParams, amplitude_m: float,
                    fit: Sequence[FitParam] = ("kappa",), options: FitOptions | None = None,
                    predict: Predictor = model_speeds_mm_s) -> FitResult:
    """Fit kappa (and the amplitude if asked) of `nominal` to `curve`; see the module docstring for the method."""
    options = options or FitOptions()
    fitted = _check_params(fit)
    usable = np.isfinite(curve.mean_mm_s)
    freqs = curve.freq_hz[usable]
    if freqs.size < len(fitted) + 2:
        raise AnalysisError(f"only {freqs.size} frequencies with a measured speed — widen --range or measure more "
                            "steps before fitting")
    problem = _Problem(freqs, curve.mean_mm_s[usable], _weights(curve.sem_mm_s[usable]), nominal, amplitude_m,
                       predict)
    log_a0 = 0.0  # log-parameters are relative to the nominal kappa and amplitude
    grid = np.linspace(math.log(options.kappa_span[0]), math.log(options.kappa_span[1]), options.grid_points)
    fit_amplitude = "amplitude" in fitted
    profile = [problem.chi2_scaled(k, log_a0) if fit_amplitude else (problem.chi2(k, log_a0), 1.0) for k in grid]
    chi2s = np.array([c for c, _ in profile])
    if not np.isfinite(chi2s).any():
        raise AnalysisError("the model gives no finite speed anywhere in the kappa search range — check the "
                            "robot profile or narrow --range")
    best = int(np.nanargmin(chi2s))
    if fit_amplitude:
        theta, chi2_min = _refine_both(problem, grid, best, profile[best][1], log_a0, options)
    else:
        theta, chi2_min = _refine_kappa(problem, grid, best, log_a0, options)
    log_k, log_a = theta[0], (theta[1] if fit_amplitude else log_a0)
    dof = freqs.size - len(fitted)
    scale_sq = max(1.0, chi2_min / dof) if dof > 0 else 1.0
    errors = _errors(problem, log_k, log_a, fit_amplitude, scale_sq, options.rel_step)
    kappa, amplitude = nominal.kappa * math.exp(log_k), amplitude_m * math.exp(log_a)
    step = grid[1] - grid[0]
    return FitResult(
        fitted=fitted, kappa=kappa, kappa_err=_abs_err(kappa, errors[0]), kappa_nominal=nominal.kappa,
        amplitude_m=amplitude, amplitude_err_m=_abs_err(amplitude, errors[1]) if fit_amplitude else None,
        amplitude_nominal_m=amplitude_m, chi2=float(chi2_min), dof=dof, error_scale=math.sqrt(scale_sq),
        n_points=int(freqs.size), freq_lo_hz=float(freqs[0]), freq_hi_hz=float(freqs[-1]),
        evaluations=problem.evaluations, at_search_edge=not grid[0] + step / 2 < log_k < grid[-1] - step / 2,
        profile=[ProfilePoint(kappa=nominal.kappa * math.exp(k), chi2=float(c)) for k, c in zip(grid, chi2s)],
    )


class _Problem:
    """The measured curve and the model at log(kappa/nominal), log(amplitude/nominal); counts the sweeps."""

    def __init__(self, freqs: np.ndarray, measured: np.ndarray, weights: np.ndarray, nominal: RobotParams,
                 amplitude_m: float, predict: Predictor) -> None:
        self.freqs, self.measured, self.weights = freqs, measured, weights
        self.nominal, self.amplitude_m, self.predict = nominal, amplitude_m, predict
        self.evaluations = 0

    def speeds(self, log_kappa: float, log_amplitude: float) -> np.ndarray:
        self.evaluations += 1
        params = self.nominal.model_copy(update={"kappa": self.nominal.kappa * math.exp(log_kappa)})
        try:
            return np.asarray(self.predict(params, self.amplitude_m * math.exp(log_amplitude), self.freqs),
                              dtype=float)
        except AnalysisError:
            return np.full(self.freqs.size, np.nan)  # the model breaks down here: this kappa is not a candidate

    def chi2(self, log_kappa: float, log_amplitude: float) -> float:
        """Weighted squared residuals; frequencies where the model broke down (NaN) count as average ones."""
        terms = self.weights * (self.measured - self.speeds(log_kappa, log_amplitude)) ** 2
        finite = np.isfinite(terms)
        if finite.sum() < 0.5 * terms.size:
            return math.inf
        return float(np.sum(terms[finite]) * terms.size / finite.sum())

    def chi2_scaled(self, log_kappa: float, log_amplitude: float) -> tuple[float, float]:
        """chi² with the best linear speed scale (closed form), and that scale: locates the basin cheaply."""
        model = self.speeds(log_kappa, log_amplitude)
        if np.isfinite(model).sum() < 0.5 * model.size:
            return math.inf, 1.0
        model = np.nan_to_num(model)
        denominator = float(np.sum(self.weights * model**2))
        if not math.isfinite(denominator) or denominator <= 0:
            return math.inf, 1.0
        scale = max(float(np.sum(self.weights * model * self.measured)) / denominator, 1e-3)
        return float(np.sum(self.weights * (self.measured - scale * model) ** 2)), scale


def _refine_kappa(problem: _Problem, grid: np.ndarray, best: int, log_a: float,
                  options: FitOptions) -> tuple[np.ndarray, float]:
    """Bounded Brent between the best grid point's neighbours."""
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    found = minimize_scalar(lambda k: problem.chi2(k, log_a), bounds=(lo, hi), method="bounded",
                            options={"xatol": options.xtol})
    return np.array([found.x]), float(found.fun)


def _refine_both(problem: _Problem, grid: np.ndarray, best: int, speed_scale: float, log_a0: float,
                 options: FitOptions) -> tuple[np.ndarray, float]:
    """Nelder–Mead over (log kappa, log amplitude), started where the speed scale says the amplitude lies."""
    log_k = grid[best]
    # Speed is not linear in amplitude; measure its local power law to turn the speed scale into an amplitude.
    base = problem.speeds(log_k, log_a0)
    raised = problem.speeds(log_k, log_a0 + 0.1)
    weights = problem.weights * np.isfinite(base) * np.isfinite(raised)
    ratio = np.sum(weights * np.nan_to_num(raised * base)) / max(np.sum(weights * np.nan_to_num(base**2)), 1e-300)
    power = math.log(ratio) / 0.1 if ratio > 0 else 1.0
    power = min(max(power, 0.5), 4.0)
    lo_a, hi_a = log_a0 + math.log(options.amplitude_span[0]), log_a0 + math.log(options.amplitude_span[1])
    start = np.array([log_k, min(max(log_a0 + math.log(speed_scale) / power, lo_a), hi_a)])
    step = grid[1] - grid[0]

    def objective(theta: np.ndarray) -> float:
        if not (grid[0] <= theta[0] <= grid[-1] and lo_a <= theta[1] <= hi_a):
            return math.inf
        return problem.chi2(theta[0], theta[1])

    simplex = np.array([start, start + [step, 0.0], start + [0.0, 0.1]])
    found = minimize(objective, start, method="Nelder-Mead",
                     options={"initial_simplex": simplex, "xatol": 10 * options.xtol, "fatol": 0.01, "maxfev": 300})
    return np.asarray(found.x, dtype=float), float(found.fun)


def _errors(problem: _Problem, log_k: float, log_a: float, fit_amplitude: bool, scale_sq: float,
            rel_step: float) -> list[float | None]:
    """1-sigma errors in log-parameters from the Gauss–Newton covariance s² (JᵀWJ)⁻¹."""
    h = math.log1p(rel_step)
    columns = [(problem.speeds(log_k + h, log_a) - problem.speeds(log_k - h, log_a)) / (2 * h)]
    if fit_amplitude:
        columns.append((problem.speeds(log_k, log_a + h) - problem.speeds(log_k, log_a - h)) / (2 * h))
    jac = np.column_stack(columns)
    finite = np.all(np.isfinite(jac), axis=1)
    jac, weights = jac[finite], problem.weights[finite]
    information = jac.T @ (weights[:, None] * jac)
    try:
        covariance = scale_sq * np.linalg.inv(information)
    except np.linalg.LinAlgError:
        return [None, None]
    diagonal = np.diag(covariance)
    out: list[float | None] = [math.sqrt(v) if v > 0 and math.isfinite(v) else None for v in diagonal]
    return out + [None] * (2 - len(out))


def _abs_err(value: float, log_err: float | None) -> float | None:
    return None if log_err is None else value * log_err


def _weights(sem: np.ndarray) -> np.ndarray:
    """1/sem²; a curve without any scatter estimate is weighted uniformly (1 mm/s)."""
    sem = np.asarray(sem, dtype=float)
    good = np.isfinite(sem) & (sem > 0)
    if not good.any():
        return np.ones(sem.size)
    floor = float(np.min(sem[good]))
    return 1.0 / np.where(good, sem, floor) ** 2


def _check_params(fit: Sequence[str]) -> list[FitParam]:
    names = list(dict.fromkeys(fit))
    unknown = [n for n in names if n not in ("kappa", "amplitude")]
    if unknown or "kappa" not in names:
        raise AnalysisError(f"cannot fit {', '.join(unknown) or 'without kappa'} — fit 'kappa', or 'kappa' "
                            "and 'amplitude'")
    return names  # type: ignore[return-value]
