"""Model parameters (any of kappa, amplitude, damping, mu_k, mu_s) that best match a measured speed curve.

Method (weighted least squares; docs/model.md "Fits" gives the reasons and the coverage figures):
- Measurement variance of each mean speed: with >= 2 repeats a scatter model pooled over all frequencies,
  var(v) = a + b v² (an absolute and a relative part, maximum likelihood on the per-point sample variances
  between repeats), divided by the point's number of repeats (`_pooled_weights`): one point's own variance from
  2 or 3 repeats is too uncertain to weigh it by. With 1 repeat every point weighs the same.
- Search units: log(kappa / nominal), log(amplitude / nominal), damping in % of critical damping of the stick
  mode, mu_k and mu_s as they are.
- Basin: when kappa is fitted, a profile scan over the whole kappa range in 1 % steps (the chi² of the raw model
  with the best linear speed scale, so that a fit and its nested smaller fit start alike) picks the basin.
- Nested stages, one parameter more each (kappa, then amplitude, damping, mu_k, mu_s in that order): every stage
  evaluates the model on a design of points in a box around the optimum so far, fits a smooth surface to each
  frequency's speeds (`labrig.analysis.fit_surface`), and minimises chi² on it globally over the box. The model's
  scatter about the surface at each frequency (chaotic and grazing frequencies jump between nearby parameter
  values) is the model's own prediction variance and is added to the measurement variance (the largest seen
  over the stages; a frequency where it exceeds the measurement error is left out, CHAOS_RATIO, at most half
  of them). A stage's
  surface adds only terms that vanish at the smaller fit's value of the new parameter, its weights are never
  larger, and it starts from the smaller fit's optimum, so freeing a parameter can never raise chi²; the boxes
  move and grow until the optimum and its intervals lie inside.
- Uncertainty ("profile likelihood"): each parameter's 1-sigma interval is where its profile chi² (minimised
  over the other fitted parameters) rises by Δ = t² s² above the minimum: s² = max(1, chi²/dof), t Student's 68 %
  point for the scatter model's degrees of freedom; asymmetric when the valley is. With 1 repeat s² = chi²/dof
  ("residual scatter"). "unknown": no degrees of freedom left.
- Goodness of fit: p = P(chi²_dof > chi²). Below GOF_P the model form does not fit the data: the numbers are the
  best parameters of a wrong form, and their ± (already scaled by s) are not a confidence interval.
- Check: the chi² of every scanned design point on the final objective is compared with the reported optimum
  (`chi2_scan_min` >= `chi2`).
- A parameter whose profile does not rise by Δ within its search range is undetermined, without an error bar.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import Literal, cast

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.optimize import minimize, minimize_scalar
from scipy.stats import chi2 as chi2_dist
from scipy.stats import t as student_t

from labrig.analysis.compare import SpeedCurve
from labrig.analysis.errors import AnalysisError
from labrig.analysis.fit_surface import (
    Objective,
    Surface,
    design_points,
    fit_layer,
    hessian,
    minimise,
    monomials,
    profile_crossing,
)
from labrig.analysis.model import RobotParams

FitParam = Literal["kappa", "amplitude", "damping", "mu_k", "mu_s"]
FIT_PARAMS: tuple[str, ...] = ("kappa", "amplitude", "damping", "mu_k", "mu_s")
#: "bootstrap over repeats" is read from fits stored by earlier versions.
Uncertainty = Literal["profile likelihood", "bootstrap over repeats", "residual scatter", "unknown"]
#: A model speed curve: (params, drive amplitude in m, frequencies in Hz) -> speeds in mm/s.
Predictor = Callable[[RobotParams, float, np.ndarray], np.ndarray]
#: Below this goodness-of-fit p-value the model form is said not to fit the data.
GOF_P = 1e-3
#: First half-width of a stage's box, in search units (1 % in kappa, 8 % in amplitude, 2 % of critical damping).
HALF_WIDTH = {"kappa": 0.01, "amplitude": 0.08, "damping": 2.0, "mu_k": 0.03, "mu_s": 0.03}
#: Step of the kappa basin scan (search units: 1 %).
BASIN_STEP = 0.01
#: Most boxes one stage tries before it reports its parameter at the box edge.
MAX_PASSES = 4
#: A frequency whose model scatter exceeds this multiple of its measurement error is left out of the fit.
CHAOS_RATIO = 1.0
#: Damping values (in % of critical) the basin search tries when damping is the first fitted parameter.
DAMPING_STARTS = (0.0, 1.0, 3.0, 10.0)


class FitOptions(BaseModel):
    """Search ranges and resolution of the fit."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kappa_span: tuple[float, float] = Field((0.5, 2.0), description="kappa searched within nominal × this range")
    amplitude_span: tuple[float, float] = Field((0.2, 5.0), description="amplitude within nominal × this range")
    damping_max: float = Field(50.0, gt=0, description="damping up to this many % of critical (stick mode)")
    mu_range: tuple[float, float] = Field((0.02, 1.2), description="mu_k and mu_s searched within this range")
    design_points: int = Field(41, ge=12, le=2000, description="model evaluations per box of the first stage")
    gof_p: float = Field(GOF_P, gt=0, lt=1, description="goodness-of-fit p below which the form is rejected")
    seed: int = Field(0, description="seed of the design points of multi-parameter stages")


class ProfilePoint(BaseModel):
    kappa: float
    chi2: float


class ParamEstimate(BaseModel):
    """One fitted parameter: value, 1-sigma error (None when undetermined or unknown), nominal value.

    `err_lo` / `err_hi` are the profile interval's distances below and above the value (1 sigma); `err` their
    mean."""

    name: str
    value: float
    err: float | None
    nominal: float
    determined: bool
    unit: str
    err_lo: float | None = None
    err_hi: float | None = None


class NestedFit(BaseModel):
    """The optimum of one nested stage (the first k fitted parameters free), on the final objective."""

    fitted: list[str]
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
        "chi² along kappa around the optimum (minimised over the other fitted parameters)"))
    p_value: float | None = Field(None, description="goodness of fit: P(chi² of dof degrees of freedom > chi²)")
    gof_p: float = Field(GOF_P, description="p below which the model form is said not to fit")
    chi2_scan_min: float | None = Field(None, description="lowest chi² of the scanned design points")
    scan_points: int = 0
    nested: list[NestedFit] = Field(default_factory=list, description="optimum of each nested stage")
    model_scatter_mm_s: float | None = Field(None, description=(
        "median over frequencies of the model's own scatter about its smooth surface (1 sigma)"))
    chi2_reference: float | None = Field(None, description="chi² at a given reference point (e.g. a known truth)")
    chaotic_hz: list[float] = Field(default_factory=list, description=(
        "frequencies left out: the model's own scatter there exceeds the measurement error"))

    @property
    def chi2_reduced(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    @property
    def kappa_ratio(self) -> float:
        return self.kappa / self.kappa_nominal

    @property
    def model_form_rejected(self) -> bool:
        """The chi² is too large for the scatter: the model form does not fit these data."""
        return self.p_value is not None and self.p_value < self.gof_p

    @property
    def scan_ok(self) -> bool:
        """No scanned point beats the reported optimum."""
        return self.chi2_scan_min is None or self.chi2_scan_min >= self.chi2 - 1e-9 * max(1.0, abs(self.chi2))

    @property
    def uncertainty_note(self) -> str:
        """What the ± means, in words."""
        if self.uncertainty == "profile likelihood":
            return (f"1 sigma, profile likelihood (Δχ² on the scatter pooled over {self.repeats} repeats and the "
                    "model's own scatter)")
        if self.uncertainty == "bootstrap over repeats":
            return f"1 sigma, bootstrap over {self.repeats} repeats"
        if self.uncertainty == "residual scatter":
            return f"1 sigma from the residual scatter; {self.repeats} repeat (no scatter between repeats)"
        return "uncertainty unknown (no degrees of freedom left)"

    @property
    def verdict(self) -> str:
        """The goodness of fit in words: whether the ± can be read as uncertainties."""
        if self.p_value is None:
            return ("goodness of fit unknown (one repeat: the scatter is estimated from the residuals, so any "
                    "misfit of the model's form is counted as noise)")
        if self.model_form_rejected:
            return (f"the model form does not fit these data: χ²/dof = {self.chi2_reduced:.3g} "
                    f"(p = {self.p_value:.1e} < {self.gof_p:g}); the values are the best parameters of a wrong "
                    "form and the ± (already scaled by √(χ²/dof)) are not confidence intervals")
        return f"the model form fits within the scatter (χ²/dof = {self.chi2_reduced:.3g}, p = {self.p_value:.2g})"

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

    def __init__(self, names: Sequence[str], nominal: RobotParams, amplitude_m: float, options: FitOptions) -> None:
        self.names, self.nominal, self.amplitude_m = list(names), nominal, amplitude_m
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
        for name, v in zip(self.names, z, strict=True):
            if name == "kappa":
                out[name] = self.nominal.kappa * math.exp(v)
            elif name == "amplitude":
                out[name] = self.amplitude_m * math.exp(v)
            elif name == "damping":
                out[name] = max(v, 0.0) * self.damping_unit
            else:
                out[name] = float(v)
        return out

    def search(self, values: dict[str, float]) -> np.ndarray:
        """The search vector of physical values (names missing from `values` keep their start)."""
        z = self.start()
        for i, name in enumerate(self.names):
            if name not in values:
                continue
            v = float(values[name])
            z[i] = {"kappa": lambda x: math.log(x / self.nominal.kappa),
                    "amplitude": lambda x: math.log(x / self.amplitude_m),
                    "damping": lambda x: x / self.damping_unit}.get(name, lambda x: x)(v)
        return z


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

    def chi2(self, z: np.ndarray) -> float:
        """chi² of the raw model; where it broke down (NaN) a point counts as an average residual."""
        r = np.sqrt(self.weights) * (self.measured - self.speeds(z))
        finite = np.isfinite(r)
        if finite.sum() < 0.5 * r.size:
            return math.inf
        return float(np.sum(r[finite] ** 2) * r.size / finite.sum())

    def chi2_scaled(self, z: np.ndarray) -> tuple[float, float]:
        """chi² with the best linear speed scale (closed form), and that scale: locates the basin cheaply."""
        model = self.speeds(z)
        if np.isfinite(model).sum() < 0.5 * model.size:
            return math.inf, 1.0
        model = np.nan_to_num(model)
        return _scaled(model, self.measured, self.weights)


def _scaled(model: np.ndarray, measured: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    denominator = float(np.sum(weights * model**2))
    if not math.isfinite(denominator) or denominator <= 0:
        return math.inf, 1.0
    scale = max(float(np.sum(weights * model * measured)) / denominator, 1e-3)
    return float(np.sum(weights * (measured - scale * model) ** 2)), scale


def fit_speed_curve(curve: SpeedCurve, nominal: RobotParams, amplitude_m: float,
                    fit: Sequence[str] = ("kappa",), options: FitOptions | None = None,
                    predict: Predictor = model_speeds_mm_s, curve_kind: str = "transient",
                    reference: dict[str, float] | None = None) -> FitResult:
    """Fit the named parameters of `nominal` (and the drive amplitude) to `curve`; see `fit_curve`."""
    samples = curve.samples if curve.samples.ndim == 2 else curve.mean_mm_s[None, :]
    return fit_curve(curve.freq_hz, curve.mean_mm_s, samples, nominal, amplitude_m, fit, options=options,
                     predict=predict, curve_kind=curve_kind, reference=reference, sem_mm_s=curve.sem_mm_s)


def fit_curve(freq_hz: np.ndarray, mean_mm_s: np.ndarray, samples_mm_s: np.ndarray, nominal: RobotParams,
              amplitude_m: float, fit: Sequence[str] = ("kappa",), *, options: FitOptions | None = None,
              predict: Predictor = model_speeds_mm_s, curve_kind: str = "transient",
              reference: dict[str, float] | None = None, sem_mm_s: np.ndarray | None = None) -> FitResult:
    """Fit the named parameters (any of FIT_PARAMS) to a measured speed curve (module docstring).

    `freq_hz` (n,), `mean_mm_s` (n,) the mean speed per frequency (NaN: not measured), `samples_mm_s`
    (repeats, n) the single repeats (NaN where lost); `amplitude_m` the nominal drive amplitude; `predict` the
    model curve (default: the paper's 2-ms transient); `reference` physical values (e.g. a known truth) at which
    the fit's own chi² is also reported (`chi2_reference`).
    """
    options = options or FitOptions()
    names = _check_params(fit)
    freq = np.asarray(freq_hz, dtype=float)
    mean = np.asarray(mean_mm_s, dtype=float)
    samples = np.atleast_2d(np.asarray(samples_mm_s, dtype=float))
    if mean.shape != freq.shape or samples.shape[1] != freq.size:
        raise AnalysisError("frequencies, mean speeds and samples of the curve do not line up — pass arrays of "
                            "one length (samples: repeats x frequencies)")
    usable = np.isfinite(mean) & np.isfinite(freq)
    freqs = freq[usable]
    if freqs.size < len(names) + 2:
        raise AnalysisError(f"only {freqs.size} frequencies with a measured speed — widen --range or measure more "
                            "steps before fitting")
    measured, kept = mean[usable], samples[:, usable]
    repeats = int(kept.shape[0])
    var_meas: np.ndarray | None = None
    if repeats >= 2:
        sem = np.full(freqs.size, np.nan) if sem_mm_s is None else np.asarray(sem_mm_s, dtype=float)[usable]
        w = _pooled_weights(measured, kept, sem)
        var_meas = np.where(w > 0, 1.0 / np.where(w > 0, w, 1.0), np.inf)
    space = _Space(names, nominal, amplitude_m, options)
    problem = _Problem(freqs, measured, np.ones(freqs.size) if var_meas is None else 1.0 / var_meas, space, predict)
    stages = _Stages(problem, var_meas, options, _scatter_dof(kept) if repeats >= 2 else 0)
    return stages.run(repeats, curve_kind, reference)


def _scatter_dof(samples: np.ndarray) -> int:
    """Degrees of freedom of the pooled scatter model: sum of (repeats - 1) over frequencies, less its 2."""
    n = np.sum(np.isfinite(samples), axis=0)
    return int(np.sum(np.maximum(n - 1, 0))) - 2


class _Stages:
    """The nested stages of one fit and their bookkeeping (module docstring)."""

    def __init__(self, problem: _Problem, var_meas: np.ndarray | None, options: FitOptions, scatter_dof: int) -> None:
        self.problem, self.space, self.var_meas, self.options = problem, problem.space, var_meas, options
        self.scatter_dof = scatter_dof
        n = len(self.space.names)
        self.box_lo, self.box_hi = np.full(n, np.nan), np.full(n, np.nan)
        self.centre, self.half = np.zeros(n), np.ones(n)
        self.surface = Surface((), problem.freqs.size)
        self.weights = np.ones(problem.freqs.size)
        self.var_model = np.zeros(problem.freqs.size)
        self.designs: list[np.ndarray] = []
        self.optima: list[np.ndarray] = []
        self.dof = problem.freqs.size - n

    # --- helpers ---------------------------------------------------------------------------------------------
    def _evaluate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        speeds = np.array([self.problem.speeds(z) for z in points])
        keep = np.all(np.isfinite(speeds), axis=1)
        if keep.sum() < max(8, points.shape[0] // 2):
            raise AnalysisError("the model breaks down around the fit's optimum (most nearby parameter values give "
                                "no speed) — fit over a narrower --range or fewer parameters")
        self.designs.append(points[keep])
        return points[keep], speeds[keep]

    def _delta(self, chi2: float) -> float:
        """Δχ² of a 1-sigma interval: t² s² (module docstring)."""
        if self.dof <= 0:
            return 1.0
        if self.var_meas is None:
            return chi2 / self.dof
        t = float(student_t.ppf(0.841344746, self.scatter_dof)) if self.scatter_dof > 0 else 1.0
        return t * t * max(1.0, chi2 / self.dof)

    def _weights(self, var_model: np.ndarray) -> np.ndarray:
        """1 / (measurement + model variance); 0 where the model's own scatter exceeds the measurement's
        (CHAOS_RATIO): there the model cannot predict the speed to the data's precision (chaotic frequencies)."""
        if self.var_meas is None:
            return np.ones(var_model.size)
        weights = 1.0 / (self.var_meas + var_model)
        ratio = var_model / self.var_meas
        chaotic = ratio > CHAOS_RATIO**2
        most = weights.size // 2  # never more than half of the points: past that the model itself is in doubt
        if chaotic.sum() > most:
            chaotic = np.zeros(weights.size, dtype=bool)
            chaotic[np.argsort(ratio)[::-1][:most]] = True
        return np.where(chaotic, 0.0, weights)

    @staticmethod
    def _profile(objective: Objective, z: np.ndarray, j: int, value: float, free: list[int], lower: np.ndarray,
                 upper: np.ndarray) -> float:
        """chi² with coordinate j at `value`, minimised over the other free coordinates within their box."""
        base = z.copy()
        base[j] = value
        others = [i for i in free if i != j]
        if not others:
            return objective.one(base)

        def at(u: np.ndarray) -> float:
            trial = base.copy()
            trial[others] = u
            return objective.one(trial)

        bounds = [(float(lower[free.index(i)]), float(upper[free.index(i)])) for i in others]
        start = np.clip(z[others], [b[0] for b in bounds], [b[1] for b in bounds])
        if len(others) == 1:
            found = minimize_scalar(lambda u: at(np.array([u])), bounds=bounds[0], method="bounded",
                                    options={"xatol": 1e-7 * max(1.0, bounds[0][1] - bounds[0][0])})
            return float(min(found.fun, at(start)))
        found = minimize(at, start, method="L-BFGS-B", bounds=bounds, options={"maxiter": 200})
        return float(min(found.fun, at(start)))

    def _crossings(self, objective: Objective, z: np.ndarray, chi2: float, j: int, free: list[int],
                   lower: np.ndarray, upper: np.ndarray) -> tuple[float | None, float | None]:
        target = chi2 + self._delta(chi2)
        k = free.index(j)

        def prof(v: float) -> float:
            return self._profile(objective, z, j, v, free, lower, upper)

        sigma = self._sigma_guess(objective, z, chi2, j)
        return (profile_crossing(prof, float(z[j]), float(lower[k]), target, sigma),
                profile_crossing(prof, float(z[j]), float(upper[k]), target, sigma))

    def _sigma_guess(self, objective: Objective, z: np.ndarray, chi2: float, j: int) -> float:
        """A first guess of the 1-sigma distance along coordinate j from the curvature (the walk's step)."""
        h = 1e-3 * self.half[j] if self.half[j] > 0 else 1e-5
        e = np.zeros(z.size)
        e[j] = h
        curv = (objective.one(z + e) - 2 * chi2 + objective.one(z - e)) / h**2
        return math.sqrt(2 * self._delta(chi2) / curv) if curv > 0 else max(self.half[j], 1e-6)

    # --- the stages ------------------------------------------------------------------------------------------
    def basin(self) -> np.ndarray:
        """The start of the first stage: the kappa profile scan (or a few damping values)."""
        space, problem = self.space, self.problem
        z = space.start()
        if space.names[0] == "kappa":
            grid = np.arange(space.lower[0], space.upper[0] + 0.5 * BASIN_STEP, BASIN_STEP)
            grid = np.clip(grid, space.lower[0], space.upper[0])
            chi2s = []
            for v in grid:  # with the best speed scale whether or not the amplitude is fitted: the same basin
                trial = z.copy()  # (and so the same first stage) for a fit and its nested smaller fit
                trial[0] = v
                chi2s.append(problem.chi2_scaled(trial)[0])
            if not np.any(np.isfinite(chi2s)):
                raise AnalysisError("the model gives no finite speed anywhere in the kappa search range — check the "
                                    "robot profile or narrow --range")
            z[0] = grid[int(np.nanargmin(np.where(np.isfinite(chi2s), chi2s, np.nan)))]
        elif space.names[0] == "damping":
            starts = [float(np.clip(d, space.lower[0], space.upper[0])) for d in DAMPING_STARTS]
            chi2s = []
            for d in starts:
                trial = z.copy()
                trial[0] = d
                chi2s.append(problem.chi2(trial))
            z[0] = starts[int(np.argmin(chi2s))]
        return z

    def first(self, z: np.ndarray) -> np.ndarray:
        """Stage 1: the first parameter alone, on a 1-D design; fixes the weights (with the model's scatter)."""
        space, name = self.space, self.space.names[0]
        count = self.options.design_points
        centre = float(z[0])
        half = max(HALF_WIDTH[name], 1.5 * BASIN_STEP) if name == "kappa" else HALF_WIDTH[name]
        for attempt in range(MAX_PASSES):
            lo, hi = max(centre - half, space.lower[0]), min(centre + half, space.upper[0])
            points = np.repeat(z[None, :], count, axis=0)
            points[:, 0] = np.linspace(lo, hi, count)
            points, speeds = self._evaluate(points)
            surface, var_model = fit_layer(Surface((), self.problem.freqs.size), points, speeds, (0,),
                                           np.array([centre]), np.array([half]), None)
            weights = self._weights(var_model)
            self.dof = int(np.sum(weights > 0)) - len(space.names)
            objective = Objective(surface, self.problem.measured, weights)
            bounds_lo, bounds_hi = np.array([lo]), np.array([hi])
            zopt, chi2 = minimise(objective, z, [0], bounds_lo, bounds_hi, [z])
            down, up = self._crossings(objective, zopt, chi2, 0, [0], bounds_lo, bounds_hi)
            last = attempt == MAX_PASSES - 1
            open_side = (down is None and lo > space.lower[0]) or (up is None and hi < space.upper[0])
            if not last and open_side:
                centre, half = float(zopt[0]), 2.0 * half
                continue
            width = max(zopt[0] - (down if down is not None else lo), (up if up is not None else hi) - zopt[0])
            if not last and abs(zopt[0] - centre) > 0.6 * half:
                centre, half = float(zopt[0]), max(HALF_WIDTH[name], 4.0 * width)
                continue
            break
        self.surface, self.weights, self.var_model = surface, weights, var_model
        self.dof = int(np.sum(weights > 0)) - len(space.names)
        self.box_lo[0], self.box_hi[0], self.centre[0], self.half[0] = lo, hi, 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.optima.append(zopt)
        return zopt

    def next(self, k: int, z: np.ndarray) -> np.ndarray:
        """Stage k + 1: parameter k freed, terms that vanish at its value so far added to the surface."""
        space, name = self.space, self.space.names[k]
        origin_q = float(z[k])
        centre = origin_q
        if name == "amplitude":  # speed grows about as amplitude²: start from the best linear speed scale
            _c, scale = _scaled(self.surface.predict(z)[0], self.problem.measured, self.weights)
            centre = float(np.clip(0.5 * math.log(scale), space.lower[k], space.upper[k]))
        half = HALF_WIDTH[name]
        free = list(range(k + 1))
        count = max(48, 6 * len(monomials(k + 1, 3, None)))
        for attempt in range(MAX_PASSES):
            lo_q = max(min(centre - half, origin_q - 0.25 * half), space.lower[k])
            hi_q = min(max(centre + half, origin_q + 0.25 * half), space.upper[k])
            lower = np.append(self.box_lo[:k], lo_q)
            upper = np.append(self.box_hi[:k], hi_q)
            points = np.repeat(z[None, :], count + 1, axis=0)
            points[:count, : k + 1] = design_points(lower, upper, count, self.options.seed + k)
            points, speeds = self._evaluate(points)
            surface, var_k = fit_layer(self.surface, points, speeds, tuple(free),
                                       np.append(self.centre[:k], origin_q), np.append(self.half[:k], half), k)
            # the model's scatter in the new direction too (a frequency may be chaotic in amplitude only); never
            # less than before, so the weights only fall and the smaller fits' chi² can only drop on this objective
            var_model = np.maximum(self.var_model, var_k)
            weights = self._weights(var_model)
            self.dof = int(np.sum(weights > 0)) - len(space.names)
            objective = Objective(surface, self.problem.measured, weights)
            at_design = objective.many(points)
            zopt, chi2 = minimise(objective, z, free, lower, upper, [z, points[int(np.argmin(at_design))]],
                                  self.options.seed)
            down, up = self._crossings(objective, zopt, chi2, k, free, lower, upper)
            last = attempt == MAX_PASSES - 1
            open_side = (down is None and lo_q > space.lower[k]) or (up is None and hi_q < space.upper[k])
            if not last and open_side:
                centre, half = float(zopt[k]), 2.0 * half
                continue
            width = max(zopt[k] - (down if down is not None else lo_q), (up if up is not None else hi_q) - zopt[k])
            if not last and abs(zopt[k] - centre) > 0.6 * half:
                centre, half = float(zopt[k]), max(HALF_WIDTH[name], 4.0 * width)
                continue
            break
        self.surface, self.weights, self.var_model = surface, weights, var_model
        self.box_lo[k], self.box_hi[k] = lo_q, hi_q
        self.centre[k], self.half[k] = 0.5 * (lo_q + hi_q), 0.5 * (hi_q - lo_q)
        self.optima.append(zopt)
        return zopt

    def run(self, repeats: int, curve_kind: str, reference: dict[str, float] | None) -> FitResult:
        z = self.first(self.basin())
        for k in range(1, len(self.space.names)):
            z = self.next(k, z)
        return self._result(z, repeats, curve_kind, reference)

    # --- the result ------------------------------------------------------------------------------------------
    def _result(self, z: np.ndarray, repeats: int, curve_kind: str, reference: dict[str, float] | None
                ) -> FitResult:
        space, names = self.space, self.space.names
        objective = Objective(self.surface, self.problem.measured, self.weights)
        chi2 = objective.one(z)
        free = list(range(len(names)))
        kind: Uncertainty = "unknown" if self.dof <= 0 else (
            "residual scatter" if self.var_meas is None else "profile likelihood")
        values = space.values(z)
        estimates = []
        for j, name in enumerate(names):
            down, up = self._crossings(objective, z, chi2, j, free, self.box_lo, self.box_hi)
            at_lo, at_hi = z[j] <= space.lower[j] + 1e-9, z[j] >= space.upper[j] - 1e-9
            err_lo = None if down is None else values[name] - _value(space, z, j, down)
            err_hi = None if up is None else _value(space, z, j, up) - values[name]
            sides = [e for e in (err_lo, err_hi) if e is not None]
            determined = bool(sides) and (len(sides) == 2 or at_lo or at_hi)
            err = float(np.mean(sides)) if determined and kind != "unknown" else None
            nominal = {"kappa": space.nominal.kappa, "amplitude": space.amplitude_m, "damping": space.nominal.damping,
                       "mu_k": space.nominal.mu_k, "mu_s": space.nominal.mu_s}[name]
            unit = {"kappa": "N·m/rad", "amplitude": "m", "damping": "N·m·s/rad"}.get(name, "")
            estimates.append(ParamEstimate(
                name=name, value=values[name], err=err, nominal=nominal, determined=determined or kind == "unknown",
                unit=unit, err_lo=err_lo if determined else None, err_hi=err_hi if determined else None))
        get = {e.name: e for e in estimates}
        scanned = np.vstack(self.designs)
        scan_chi2 = objective.many(scanned)
        p_value = (float(chi2_dist.sf(chi2, self.dof)) if self.var_meas is not None and self.dof > 0 else None)
        scale_sq = self._delta(chi2) if kind != "unknown" else 1.0
        if self.var_meas is not None and self.scatter_dof > 0:
            scale_sq /= float(student_t.ppf(0.841344746, self.scatter_dof)) ** 2
        return FitResult(
            fitted=_check_params(names), kappa=values.get("kappa", space.nominal.kappa),
            kappa_err=get["kappa"].err if "kappa" in get else None, kappa_nominal=space.nominal.kappa,
            amplitude_m=values.get("amplitude", space.amplitude_m),
            amplitude_err_m=get["amplitude"].err if "amplitude" in get else None,
            amplitude_nominal_m=space.amplitude_m, estimates=estimates, correlation=self._correlation(objective, z),
            uncertainty=kind, repeats=repeats, curve="steady" if curve_kind == "steady" else "transient",
            chi2=chi2, dof=self.dof, error_scale=math.sqrt(max(scale_sq, 0.0)),
            n_points=int(np.sum(self.weights > 0)),
            freq_lo_hz=float(self.problem.freqs[0]), freq_hi_hz=float(self.problem.freqs[-1]),
            evaluations=self.problem.evaluations,
            at_search_edge="kappa" in names and bool(z[0] <= space.lower[0] + 0.25 * BASIN_STEP
                                                     or z[0] >= space.upper[0] - 0.25 * BASIN_STEP),
            profile=self._kappa_profile(objective, z), p_value=p_value, gof_p=self.options.gof_p,
            chi2_scan_min=float(np.min(scan_chi2)), scan_points=int(scanned.shape[0]),
            nested=[NestedFit(fitted=list(names[: k + 1]), chi2=objective.one(zk)) for k, zk in enumerate(self.optima)],
            model_scatter_mm_s=float(np.median(np.sqrt(self.var_model))),
            chaotic_hz=[float(f) for f in self.problem.freqs[self.weights == 0]] if self.var_meas is not None else [],
            chi2_reference=None if reference is None else objective.one(space.search(reference)),
        )

    def _kappa_profile(self, objective: Objective, z: np.ndarray) -> list[ProfilePoint]:
        if "kappa" not in self.space.names:
            return []
        free = list(range(len(self.space.names)))
        grid = np.linspace(self.box_lo[0], self.box_hi[0], 41)
        return [ProfilePoint(kappa=self.space.nominal.kappa * math.exp(v),
                             chi2=self._profile(objective, z, 0, float(v), free, self.box_lo, self.box_hi))
                for v in grid]

    def _correlation(self, objective: Objective, z: np.ndarray) -> list[list[float]]:
        n = z.size
        if n == 1:
            return [[1.0]]
        h = hessian(objective.one, z, 1e-3 * self.half)
        try:
            cov = 2.0 * np.linalg.inv(h)
        except np.linalg.LinAlgError:
            return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            return [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
        return _correlation(cov)


def _value(space: _Space, z: np.ndarray, j: int, v: float) -> float:
    trial = z.copy()
    trial[j] = v
    return space.values(trial)[space.names[j]]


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
    if not found.success:
        return _weights(sem)
    a, b = _relative_upper_bound(nll, found.x, float(found.fun), scale)
    model = a + b * mean**2
    if not np.all(np.isfinite(model[n > 0])):
        return _weights(sem)
    return np.where(n > 0, n / np.where(model > 0, model, 1.0), 0.0)


#: The relative scatter b is taken at this many sigma above its estimate (profile likelihood, one-sided).
RELATIVE_SCATTER_Z = 2.0


def _relative_upper_bound(nll: Callable[[np.ndarray], float], best: np.ndarray, nll_min: float,
                          scale: float) -> tuple[float, float]:
    """(a, b) with b at its upper RELATIVE_SCATTER_Z-sigma profile-likelihood bound and a re-fitted there.

    Why: over a range with one or two fast points (a narrow resonance peak) the relative part of the scatter
    rests on those points' 2-dof sample variances, so its estimate is often far too small, and the fastest
    point, the one that fixes kappa, is then weighed far beyond its real precision. The upper bound costs a
    little width where b is well measured and keeps the errors honest where it is not.
    """
    from scipy.optimize import brentq
    from scipy.optimize import minimize_scalar as minimise_1d

    # nll = sum dof (log model + v / model) is -2 log L + const: its profile rises by z² at z sigma
    def profile(log_b: float) -> tuple[float, float]:
        found = minimise_1d(lambda u: nll(np.array([u, log_b])), bracket=(best[0] - 1, best[0] + 1))
        return float(found.fun), float(found.x)

    def rise(log_b: float) -> float:
        return profile(log_b)[0] - nll_min - RELATIVE_SCATTER_Z**2

    upper, previous = best[1] + 12, best[1]
    for step in (0.5, 1, 2, 3, 4, 6, 8, 12):
        if rise(best[1] + step) > 0:
            try:
                upper = brentq(rise, previous, best[1] + step, xtol=1e-3)
            except ValueError:
                upper = best[1] + step
            break
        previous = best[1] + step
    _, log_a = profile(upper)
    return math.exp(log_a) * scale, math.exp(upper)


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
    return cast(list[FitParam], sorted(names, key=FIT_PARAMS.index))
