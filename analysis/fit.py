"""Model parameters (any of kappa, amplitude, damping, mu_k, mu_s) that best match a measured speed curve.

Method (weighted least squares, documented in docs/model.md "Fits"):
- residuals r_i(theta) = sqrt(w_i) (mean_i - v_i(theta)) over the measured frequencies. With >= 2 repeats
  w_i = n_i / var(v_i), var(v) = a + b v² a scatter model pooled over all frequencies (maximum likelihood on
  the per-point sample variances between repeats): a single point's own variance from 2 or 3 repeats is too
  uncertain to weigh it by (`_pooled_weights`); with 1 repeat every point weighs the same (the tracking error
  is no measure of the scatter).
- Parameters are searched as log(kappa / nominal), log(amplitude / nominal), damping in units of 1 % of
  critical damping of the stick mode, and mu_k, mu_s as they are. When kappa is fitted, a grid over kappa (even
  in resonance frequency) first finds the basin, profiling a linear speed scale when the amplitude is fitted
  too; scipy's bounded trust-region least squares then refines every fitted parameter together.
- Uncertainty, stated in `FitResult.uncertainty`:
  - "bootstrap over repeats" (>= 2 repeats): whole repeats are resampled with replacement, the mean curve
    rebuilt and the fit re-solved to first order (one Gauss-Newton step from the optimum with the optimum's
    Jacobian); the covariance of those solutions times n/(n-1) (the bootstrap's small-sample bias), inflated
    by s² = max(1, chi²/dof) when the model misses the data by more than their scatter; each error is the
    larger of that and the chi² surface's (below), widened by Student's t (68 %, n - 1 dof) for few repeats.
  - "residual scatter" (1 repeat): cov = s² (JᵀJ)⁻¹ with s² = chi²/dof of the unit-weight residuals.
  - "unknown": no degrees of freedom left.
- A parameter the data cannot determine (its 1-sigma error exceeds half its search range, or the Jacobian has
  no independent column for it) is reported as undetermined, without an error bar.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from labrig.analysis.compare import SpeedCurve
from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import RobotParams

FitParam = Literal["kappa", "amplitude", "damping", "mu_k", "mu_s"]
FIT_PARAMS: tuple[str, ...] = ("kappa", "amplitude", "damping", "mu_k", "mu_s")
Uncertainty = Literal["bootstrap over repeats", "residual scatter", "unknown"]
#: A model speed curve: (params, drive amplitude in m, frequencies in Hz) -> speeds in mm/s.
Predictor = Callable[[RobotParams, float, np.ndarray], np.ndarray]
#: Refinements started from the best basin-search points (distinct basins of a multi-parameter fit).
REFINED_STARTS = 3
#: A parameter whose 1-sigma error exceeds this fraction of its search range is undetermined.
UNDETERMINED_FRACTION = 0.5


class FitOptions(BaseModel):
    """Search ranges and resolution of the fit."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kappa_span: tuple[float, float] = Field((0.5, 2.0), description="kappa searched within nominal × this range")
    amplitude_span: tuple[float, float] = Field((0.2, 5.0), description="amplitude within nominal × this range")
    damping_max: float = Field(50.0, gt=0, description="damping up to this many % of critical (stick mode)")
    mu_range: tuple[float, float] = Field((0.02, 1.2), description="mu_k and mu_s searched within this range")
    grid_points: int = Field(25, ge=5, le=400, description="kappa grid points that locate the basin")
    rel_step: float = Field(0.01, gt=0, lt=0.2, description="finite-difference step (in search units)")
    xtol: float = Field(1e-4, gt=0, description="convergence in search units")
    bootstrap: int = Field(400, ge=20, le=100_000, description="bootstrap resamples of the repeats")
    seed: int = Field(0, description="seed of the bootstrap")


class ProfilePoint(BaseModel):
    kappa: float
    chi2: float


class ParamEstimate(BaseModel):
    """One fitted parameter: value, 1-sigma error (None when undetermined or unknown), nominal value."""

    name: str
    value: float
    err: float | None
    nominal: float
    determined: bool
    unit: str


class FitResult(BaseModel):
    """Fitted values with 1-sigma uncertainties, next to the nominal ones, and the quality of the fit."""

    fitted: list[FitParam]
    kappa: float
    kappa_err: float | None
    kappa_nominal: float
    amplitude_m: float
    amplitude_err_m: float | None
    amplitude_nominal_m: float
    estimates: list[ParamEstimate] = Field(default_factory=list)
    correlation: list[list[float]] = Field(default_factory=list, description="between the fitted parameters")
    uncertainty: Uncertainty = "residual scatter"
    repeats: int = 1
    curve: Literal["transient", "steady"] = "transient"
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

    @property
    def uncertainty_note(self) -> str:
        """What the ± means, in words."""
        if self.uncertainty == "bootstrap over repeats":
            return f"1 sigma, bootstrap over {self.repeats} repeats"
        if self.uncertainty == "residual scatter":
            return f"1 sigma from the residual scatter; {self.repeats} repeat (no scatter between repeats)"
        return "uncertainty unknown (no degrees of freedom left)"

    def estimate(self, name: str) -> ParamEstimate | None:
        return next((e for e in self.estimates if e.name == name), None)

    def params(self, nominal: RobotParams) -> RobotParams:
        """`nominal` with every fitted model parameter (the amplitude is a drive, not a robot parameter)."""
        update = {e.name: e.value for e in self.estimates if e.name != "amplitude"}
        return nominal.model_copy(update=update or {"kappa": self.kappa})


def model_speeds_mm_s(params: RobotParams, amplitude_m: float, freq_hz: np.ndarray,
                      executor: Executor | None = None) -> np.ndarray:
    """The default predictor: `labrig.analysis.model.sweep` with its default (paper) speed measure, in mm/s."""
    from labrig.analysis.model import sweep

    freqs = np.asarray(freq_hz, dtype=float)
    return np.asarray(sweep(params, freqs, amplitude_m, executor=executor), dtype=float) * 1e3


def steady_speeds_mm_s(params: RobotParams, amplitude_m: float, freq_hz: np.ndarray,
                       max_duration: float = 0.03, executor: Executor | None = None) -> np.ndarray:
    """Steady-state predictor (NaN where the model breaks down or does not settle within max_duration)."""
    from labrig.analysis.model import steady_sweep

    result = steady_sweep(params, np.asarray(freq_hz, dtype=float), amplitude_m, max_duration=max_duration,
                          executor=executor)
    return np.asarray(result.speed, dtype=float) * 1e3


class _Space:
    """Maps the search vector z to model parameters and back; units chosen so that steps of ~0.01 are small."""

    def __init__(self, names: list[str], nominal: RobotParams, amplitude_m: float, options: FitOptions) -> None:
        self.names, self.nominal, self.amplitude_m = names, nominal, amplitude_m
        # 1 % of critical damping of the stick mode: 2 * 0.01 * sqrt(kappa m R²)
        self.damping_unit = 0.02 * math.sqrt(nominal.kappa * nominal.mass * nominal.leg_length**2)
        mu_hi = min(options.mu_range[1], 0.999 / math.tan(nominal.theta0))
        bounds = {"kappa": tuple(math.log(v) for v in options.kappa_span),
                  "amplitude": tuple(math.log(v) for v in options.amplitude_span),
                  "damping": (0.0, options.damping_max), "mu_k": (options.mu_range[0], mu_hi),
                  "mu_s": options.mu_range}
        self.lower = np.array([bounds[n][0] for n in names], dtype=float)
        self.upper = np.array([bounds[n][1] for n in names], dtype=float)

    def start(self) -> np.ndarray:
        values = {"kappa": 0.0, "amplitude": 0.0, "damping": self.nominal.damping / self.damping_unit,
                  "mu_k": self.nominal.mu_k, "mu_s": self.nominal.mu_s}
        return np.clip([values[n] for n in self.names], self.lower, self.upper)

    def values(self, z: np.ndarray) -> dict[str, float]:
        out = {}
        for name, v in zip(self.names, z):
            if name == "kappa":
                out[name] = self.nominal.kappa * math.exp(v)
            elif name == "amplitude":
                out[name] = self.amplitude_m * math.exp(v)
            elif name == "damping":
                out[name] = max(v, 0.0) * self.damping_unit
            else:
                out[name] = float(v)
        return out

    def errors(self, z: np.ndarray, sigma: np.ndarray) -> list[float]:
        """1-sigma errors in physical units from those in search units (first order)."""
        values = self.values(z)
        scale = {"kappa": values.get("kappa", 0.0), "amplitude": values.get("amplitude", 0.0),
                 "damping": self.damping_unit, "mu_k": 1.0, "mu_s": 1.0}
        return [float(s * scale[n]) for n, s in zip(self.names, sigma)]


class _Problem:
    """The measured curve and the model at a search vector; counts the sweeps."""

    def __init__(self, freqs: np.ndarray, measured: np.ndarray, weights: np.ndarray, space: _Space,
                 predict: Predictor) -> None:
        self.freqs, self.measured, self.weights, self.space, self.predict = freqs, measured, weights, space, predict
        self.evaluations = 0

    def speeds(self, z: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        values = self.space.values(np.asarray(z, dtype=float))
        amplitude = values.pop("amplitude", self.space.amplitude_m)
        try:
            params = self.space.nominal.model_copy(update=values)
            RobotParams.model_validate(params.model_dump())
            return np.asarray(self.predict(params, amplitude, self.freqs), dtype=float)
        except (AnalysisError, ValueError):
            return np.full(self.freqs.size, np.nan)  # the model breaks down here: not a candidate

    def residuals(self, z: np.ndarray) -> np.ndarray:
        """Weighted residuals; where the model broke down (NaN) they count as an average residual."""
        r = np.sqrt(self.weights) * (self.measured - self.speeds(z))
        finite = np.isfinite(r)
        if finite.sum() < 0.5 * r.size:
            return np.full(r.size, 1e6)
        r[~finite] = math.sqrt(float(np.mean(r[finite] ** 2)))
        return r

    def chi2(self, z: np.ndarray) -> float:
        return float(np.sum(self.residuals(z) ** 2))

    def chi2_scaled(self, z: np.ndarray) -> tuple[float, float]:
        """chi² with the best linear speed scale (closed form), and that scale: locates the basin cheaply."""
        model = self.speeds(z)
        if np.isfinite(model).sum() < 0.5 * model.size:
            return math.inf, 1.0
        model = np.nan_to_num(model)
        denominator = float(np.sum(self.weights * model**2))
        if not math.isfinite(denominator) or denominator <= 0:
            return math.inf, 1.0
        scale = max(float(np.sum(self.weights * model * self.measured)) / denominator, 1e-3)
        return float(np.sum(self.weights * (self.measured - scale * model) ** 2)), scale


def fit_speed_curve(curve: SpeedCurve, nominal: RobotParams, amplitude_m: float,
                    fit: Sequence[str] = ("kappa",), options: FitOptions | None = None,
                    predict: Predictor = model_speeds_mm_s, curve_kind: str = "transient") -> FitResult:
    """Fit the named parameters of `nominal` (and the drive amplitude) to `curve`; see the module docstring."""
    options = options or FitOptions()
    names = _check_params(fit)
    usable = np.isfinite(curve.mean_mm_s)
    freqs = curve.freq_hz[usable]
    if freqs.size < len(names) + 2:
        raise AnalysisError(f"only {freqs.size} frequencies with a measured speed — widen --range or measure more "
                            "steps before fitting")
    repeats = int(curve.samples.shape[0]) if curve.samples.ndim == 2 else 1
    weights = (_pooled_weights(curve.mean_mm_s[usable], curve.samples[:, usable], curve.sem_mm_s[usable])
               if repeats >= 2 else np.ones(freqs.size))
    space = _Space(names, nominal, amplitude_m, options)
    problem = _Problem(freqs, curve.mean_mm_s[usable], weights, space, predict)
    starts, profile = _basin(problem, options)
    found = None
    for start in starts[: 1 if len(names) == 1 else REFINED_STARTS]:
        trial = least_squares(problem.residuals, start, bounds=(space.lower, space.upper), method="trf",
                              diff_step=options.rel_step, xtol=options.xtol, max_nfev=40 * len(names) + 40)
        if found is None or trial.cost < found.cost:
            found = trial
    z = np.asarray(found.x, dtype=float)
    chi2_min = float(np.sum(found.fun**2))
    dof = freqs.size - len(names)
    jac = np.asarray(found.jac, dtype=float)
    kind, cov, scale_sq = _covariance(problem, curve.samples[:, usable], jac, z, chi2_min, dof, repeats, options)
    at_edge = False
    if "kappa" in names:
        k = names.index("kappa")
        step = (space.upper[k] - space.lower[k]) / (options.grid_points - 1)
        at_edge = not space.lower[k] + step / 2 < z[k] < space.upper[k] - step / 2
    return _result(problem, z, names, kind, cov, _null_directions(jac), chi2_min, dof, scale_sq, repeats,
                   profile, at_edge, curve_kind)


#: Damping values (in % of critical) the basin search tries when damping is fitted.
DAMPING_STARTS = (0.0, 1.0, 3.0, 10.0)


def _basin(problem: _Problem, options: FitOptions) -> tuple[list[np.ndarray], list[ProfilePoint]]:
    """Starts of the refinement, best first: a kappa grid (times a few damping values when damping is fitted)."""
    space = problem.space
    start = space.start()
    damping_starts = [0.0]
    if "damping" in space.names:
        i = space.names.index("damping")
        damping_starts = [float(np.clip(d, space.lower[i], space.upper[i])) for d in DAMPING_STARTS]
    if "kappa" not in space.names:
        starts = []
        for d in damping_starts:
            z = start.copy()
            if "damping" in space.names:
                z[space.names.index("damping")] = d
            starts.append((problem.chi2(z), z))
        return [z for _c, z in sorted(starts, key=lambda item: item[0])], []
    k = space.names.index("kappa")
    grid = np.linspace(space.lower[k], space.upper[k], options.grid_points)
    with_amplitude = "amplitude" in space.names
    candidates, profile = [], []
    for d in damping_starts:
        chi2s = []
        for value in grid:
            z = start.copy()
            z[k] = value
            if "damping" in space.names:
                z[space.names.index("damping")] = d
            c, sc = problem.chi2_scaled(z) if with_amplitude else (problem.chi2(z), 1.0)
            if with_amplitude:
                a = space.names.index("amplitude")
                # speed grows about as amplitude² near the paper's drive: turn the speed scale into an amplitude
                z[a] = float(np.clip(0.5 * math.log(sc), space.lower[a], space.upper[a]))
            chi2s.append(c)
            candidates.append((c, z))
        if not profile:
            profile = [ProfilePoint(kappa=space.nominal.kappa * math.exp(v), chi2=float(c)) for v, c in zip(grid, chi2s)]
    finite = [(c, z) for c, z in candidates if math.isfinite(c)]
    if not finite:
        raise AnalysisError("the model gives no finite speed anywhere in the kappa search range — check the "
                            "robot profile or narrow --range")
    return [z for _c, z in sorted(finite, key=lambda item: item[0])], profile


def _covariance(problem: _Problem, samples: np.ndarray, jac: np.ndarray, z: np.ndarray, chi2_min: float, dof: int,
                repeats: int, options: FitOptions) -> tuple[Uncertainty, np.ndarray | None, float]:
    """(kind, covariance in search units or None, s²) as the module docstring describes."""
    pinv = _pseudo_inverse(jac)
    if pinv is None or dof <= 0:
        return "unknown", None, 1.0
    surface = _surface_covariance(problem, z, np.sqrt(np.clip(np.diag(pinv @ pinv.T), 0, None)))
    if repeats < 2:
        scale_sq = chi2_min / dof
        return "residual scatter", scale_sq * surface, scale_sq
    rng = np.random.default_rng(options.seed)
    mean = np.nanmean(samples, axis=0)
    shifts = []
    for _ in range(options.bootstrap):
        rows = samples[rng.integers(0, repeats, size=repeats)]
        with warnings.catch_warnings():  # a frequency whose drawn repeats were all lost keeps the mean
            warnings.simplefilter("ignore", category=RuntimeWarning)
            resampled = np.where(np.isfinite(rows).any(axis=0), np.nanmean(rows, axis=0), mean)
        shifts.append(pinv @ np.nan_to_num(np.sqrt(problem.weights) * (resampled - mean)))
    scale_sq = max(1.0, chi2_min / dof)
    n = jac.shape[1]
    boot = np.cov(np.array(shifts), rowvar=False).reshape(n, n) * repeats / (repeats - 1)
    # per parameter the larger of the bootstrap and the chi² surface's error, with the surface's correlations;
    # few repeats estimate their own scatter poorly: widen to a 68 % interval of Student's t with n - 1 dof
    widen = float(student_t.ppf(0.841344746, repeats - 1))
    sd = widen * np.sqrt(np.maximum(np.clip(np.diag(boot), 0, None), np.clip(np.diag(surface), 0, None)))
    corr = np.asarray(_correlation(surface))
    return "bootstrap over repeats", scale_sq * corr * np.outer(sd, sd), scale_sq


def _surface_covariance(problem: _Problem, z: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """2 H⁻¹ of a quadratic fitted to chi² on a design of +-2 sigma steps (pairs included) around z.

    The model's chi² is rough on small scales (switching sequences change), so its local Jacobian overstates
    the precision; the surface over +-2 sigma sees the bowl the data really constrain. Falls back to the
    Jacobian's (JᵀWJ)⁻¹ when the surface is not a bowl.
    """
    n = z.size
    space = problem.space
    local = np.diag(sigma**2)
    if not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
        return local
    units = [np.eye(n)[i] * sign for i in range(n) for sign in (1, -1)]
    units += [np.eye(n)[i] * si + np.eye(n)[j] * sj for i in range(n) for j in range(i + 1, n)
              for si in (1, -1) for sj in (1, -1)]
    points = [z] + [np.clip(z + 2.0 * sigma * u, space.lower, space.upper) for u in units]
    chi2 = np.array([problem.chi2(pt) for pt in points])
    deltas = (np.array(points) - z) / sigma
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    features = np.column_stack([np.ones(len(points)), deltas] + [deltas[:, i] * deltas[:, j] for i, j in pairs])
    coef = np.linalg.lstsq(features, chi2, rcond=None)[0]
    hessian = np.zeros((n, n))
    for (i, j), c in zip(pairs, coef[1 + n:]):
        hessian[i, j] = hessian[j, i] = 2.0 * c if i == j else c
    eigen = np.linalg.eigvalsh(hessian)
    if not np.all(np.isfinite(eigen)) or eigen.min() <= 0:
        return local
    return 2.0 * np.linalg.inv(hessian) * np.outer(sigma, sigma)


#: Singular values of J below this fraction of the largest mark directions the data do not constrain.
_SINGULAR = 1e-8


def _pseudo_inverse(jac: np.ndarray) -> np.ndarray | None:
    """(JᵀJ)⁻¹Jᵀ on the directions the data constrain (see `_null_directions` for the others)."""
    if not np.all(np.isfinite(jac)):
        return None
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    if s.size == 0 or s[0] <= 0:
        return None
    inv = np.where(s > _SINGULAR * s[0], 1.0 / np.where(s > 0, s, 1.0), 0.0)
    return (vt.T * inv) @ u.T


def _null_directions(jac: np.ndarray) -> np.ndarray:
    """Per parameter: True when it loads on a direction of parameter space the data do not constrain."""
    n = jac.shape[1]
    if not np.all(np.isfinite(jac)):
        return np.ones(n, dtype=bool)
    _u, s, vt = np.linalg.svd(jac, full_matrices=True)
    s_full = np.zeros(n)
    s_full[: s.size] = s
    weak = s_full <= _SINGULAR * max(s_full[0], 1e-300)
    return np.any(np.abs(vt[weak]) > 0.1, axis=0) if weak.any() else np.zeros(n, dtype=bool)


def _result(problem: _Problem, z: np.ndarray, names: list[str], kind: Uncertainty, cov: np.ndarray | None,
            unconstrained: np.ndarray, chi2_min: float, dof: int, scale_sq: float, repeats: int,
            profile: list[ProfilePoint], at_edge: bool, curve_kind: str) -> FitResult:
    space = problem.space
    values = space.values(z)
    n = len(names)
    sigma = np.sqrt(np.clip(np.diag(cov), 0, None)) if cov is not None else np.full(n, np.nan)
    errors = space.errors(z, sigma)
    spans = space.upper - space.lower
    estimates = []
    for i, name in enumerate(names):
        determined = bool(not unconstrained[i] and (kind == "unknown" or (
            np.isfinite(sigma[i]) and sigma[i] <= UNDETERMINED_FRACTION * spans[i])))
        err = errors[i] if determined and kind != "unknown" else None
        nominal = {"kappa": space.nominal.kappa, "amplitude": space.amplitude_m, "damping": space.nominal.damping,
                   "mu_k": space.nominal.mu_k, "mu_s": space.nominal.mu_s}[name]
        unit = {"kappa": "N·m/rad", "amplitude": "m", "damping": "N·m·s/rad"}.get(name, "")
        estimates.append(ParamEstimate(name=name, value=values[name], err=err, nominal=nominal,
                                       determined=determined, unit=unit))
    correlation = _correlation(cov) if cov is not None else []
    get = {e.name: e for e in estimates}
    return FitResult(
        fitted=names, kappa=values.get("kappa", space.nominal.kappa),
        kappa_err=get["kappa"].err if "kappa" in get else None, kappa_nominal=space.nominal.kappa,
        amplitude_m=values.get("amplitude", space.amplitude_m),
        amplitude_err_m=get["amplitude"].err if "amplitude" in get else None, amplitude_nominal_m=space.amplitude_m,
        estimates=estimates, correlation=correlation, uncertainty=kind, repeats=repeats, curve=curve_kind,
        chi2=chi2_min, dof=dof, error_scale=math.sqrt(scale_sq), n_points=int(problem.freqs.size),
        freq_lo_hz=float(problem.freqs[0]), freq_hi_hz=float(problem.freqs[-1]), evaluations=problem.evaluations,
        at_search_edge=at_edge, profile=profile,
    )


def _correlation(cov: np.ndarray) -> list[list[float]]:
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr = np.where(np.isfinite(corr), np.clip(corr, -1.0, 1.0), 0.0)
    np.fill_diagonal(corr, 1.0)
    return [[float(v) for v in row] for row in corr]


def _pooled_weights(mean: np.ndarray, samples: np.ndarray, sem: np.ndarray) -> np.ndarray:
    """1/SE² from a scatter model pooled over all frequencies: var(v) = a + b v² (an absolute and a relative
    part), fitted by maximum likelihood to the per-point sample variances between repeats (each a scaled
    chi² with n - 1 dof), divided by the point's number of repeats.

    Why: with a few repeats one point's own sample variance is itself so uncertain (2 dof for 3 repeats:
    1/s² has no finite mean) that points whose repeats agree by chance take over the fit, which then scatters
    beyond its stated error. Falls back to `_weights(sem)` when the model cannot be fitted.
    """
    from scipy.optimize import minimize

    n = np.sum(np.isfinite(samples), axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        var = np.where(n >= 2, np.nanvar(samples, axis=0, ddof=1), np.nan)
    good = np.isfinite(var) & np.isfinite(mean)
    if good.sum() < 3 or not np.any(var[good] > 0):
        return _weights(sem)
    v, m2, dof = var[good], mean[good] ** 2, (n[good] - 1).astype(float)
    scale = float(np.mean(v))

    def nll(z: np.ndarray) -> float:
        model = np.exp(z[0]) * scale + np.exp(z[1]) * m2
        return float(np.sum(dof * (np.log(model) + v / model)))

    start = np.log([0.5, max(0.5 * scale / max(float(np.mean(m2)), 1e-12), 1e-12)])
    found = minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-8, "maxiter": 2000})
    a, b = math.exp(found.x[0]) * scale, math.exp(found.x[1])
    model = a + b * mean**2
    if not found.success or not np.all(np.isfinite(model[n > 0])):
        return _weights(sem)
    return np.where(n > 0, n / np.where(model > 0, model, 1.0), 0.0)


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
    unknown = [n for n in names if n not in FIT_PARAMS]
    if unknown or not names:
        raise AnalysisError(f"cannot fit {', '.join(unknown) or 'nothing'} — fit any of {', '.join(FIT_PARAMS)}")
    return sorted(names, key=FIT_PARAMS.index)  # type: ignore[return-value]
