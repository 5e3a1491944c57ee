"""A smooth stand-in for the model's speed curve near a fit's optimum, its chi², minimum and profile intervals.

Why: the model's 2-ms transient is a rough function of its parameters. Where the motion is chaotic or grazing
(e.g. 24-30 kHz at 60deg) the speed at one frequency jumps by several tenths of a mm/s between kappa values
0.025 % apart, while elsewhere (the forward peak) it moves smoothly and steeply. The chi² of the raw model is then
a rough surface whose local minima are set by those jumps, a minimiser stalls on it, and its curvature says
nothing about the uncertainty. Here the model is evaluated on a design of points in a box around the optimum and
a polynomial (total degree <= 3 in the box's scaled coordinates) is fitted to every frequency's speeds: it is the
model's *expected* speed over parameters closer than the data can resolve, and the scatter of the model about it
is the model's own prediction scatter at that frequency (added to the measurement variance by the caller).

Nested fits are layers: the surface of a fit with one more free parameter q is the smaller fit's surface plus
terms that all vanish at q's value in the smaller fit, so at that value both fits have the same chi², and freeing
q can never raise the chi² minimum.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, minimize
from scipy.stats import qmc

#: Total degree of the polynomial fitted to each frequency's speeds over a box.
DEGREE = 3


def monomials(d: int, degree: int, must_include: int | None) -> list[tuple[int, ...]]:
    """Exponent tuples of the monomials of total degree <= `degree` in d variables; with `must_include` only
    those in which that variable appears (so the terms vanish where it is 0)."""
    out = [e for e in itertools.product(range(degree + 1), repeat=d) if sum(e) <= degree]
    if must_include is not None:
        out = [e for e in out if e[must_include] > 0]
    return sorted(out, key=lambda e: (sum(e), e))


def features(x: np.ndarray, exps: list[tuple[int, ...]]) -> np.ndarray:
    """Design matrix (n, len(exps)) of the monomials at scaled points x (n, d)."""
    x = np.atleast_2d(x)
    cols = [np.prod(x ** np.array(e, dtype=float), axis=1) for e in exps]
    return np.column_stack(cols)


@dataclass(frozen=True)
class Layer:
    """One stage's terms: variables `idx` (into the fit's parameter vector), scaled x = (z - origin) / scale."""

    idx: tuple[int, ...]
    origin: np.ndarray
    scale: np.ndarray
    exps: list[tuple[int, ...]]
    coef: np.ndarray  # (n_terms, n_freq)

    def predict(self, z: np.ndarray) -> np.ndarray:
        x = (z[:, list(self.idx)] - self.origin) / self.scale
        return features(x, self.exps) @ self.coef


@dataclass(frozen=True)
class Surface:
    """The sum of the layers: the smooth model speeds (mm/s) at points z (n, n_params) in search units."""

    layers: tuple[Layer, ...]
    n_freq: int

    def predict(self, z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(np.asarray(z, dtype=float))
        out = np.zeros((z.shape[0], self.n_freq))
        for layer in self.layers:
            out += layer.predict(z)
        return out

    def with_layer(self, layer: Layer) -> Surface:
        return Surface(self.layers + (layer,), self.n_freq)


def fit_layer(surface: Surface, design: np.ndarray, speeds: np.ndarray, idx: tuple[int, ...], origin: np.ndarray,
              scale: np.ndarray, new: int | None) -> tuple[Surface, np.ndarray]:
    """Add a layer fitted (least squares) to what `surface` leaves of the model's `speeds` on `design`; returns
    the new surface and each frequency's scatter variance of the model about it (mm²/s², unbiased)."""
    exps = monomials(len(idx), DEGREE, new)
    x = (design[:, list(idx)] - origin) / scale
    matrix = features(x, exps)
    rest = speeds - surface.predict(design)
    coef, *_ = np.linalg.lstsq(matrix, rest, rcond=None)
    resid = rest - matrix @ coef
    dof = max(1, design.shape[0] - len(exps))
    variance = np.sum(resid**2, axis=0) / dof
    return surface.with_layer(Layer(idx, origin, scale, exps, coef)), variance


def design_points(lower: np.ndarray, upper: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """`count` points filling the box: an even grid in one dimension, a scrambled Sobol' set in more."""
    d = lower.size
    if d == 1:
        return np.linspace(lower[0], upper[0], count)[:, None]
    sample = qmc.Sobol(d, scramble=True, seed=seed).random_base2(max(1, math.ceil(math.log2(count))))[:count]
    return qmc.scale(sample, lower, upper)


class Objective:
    """chi²(z) = sum_i w_i (y_i - P_i(z))² of the measured speeds y against a surface P, at search vectors z."""

    def __init__(self, surface: Surface, measured: np.ndarray, weights: np.ndarray) -> None:
        self.surface, self.measured, self.weights = surface, measured, weights

    def many(self, z: np.ndarray) -> np.ndarray:
        r = self.measured[None, :] - self.surface.predict(z)
        return np.sum(self.weights[None, :] * r**2, axis=1)

    def one(self, z: np.ndarray) -> float:
        return float(self.many(np.asarray(z, dtype=float)[None, :])[0])


def minimise(objective: Objective, base: np.ndarray, free: list[int], lower: np.ndarray, upper: np.ndarray,
             starts: list[np.ndarray], seed: int = 0) -> tuple[np.ndarray, float]:
    """Global minimum of the objective over the box [lower, upper] of the `free` coordinates of `base`: a dense
    set of candidates (a fine grid in one dimension, Sobol' points in more) and `starts`, then bounded L-BFGS-B
    from the best few. Never returns a point worse than the best candidate or start."""
    d = len(free)
    dense = design_points(lower, upper, 4001 if d == 1 else 4096, seed)
    cands = np.vstack([dense] + [np.asarray(s, dtype=float)[free][None, :] for s in starts])
    cands = np.clip(cands, lower, upper)

    def full(v: np.ndarray) -> np.ndarray:
        out = np.repeat(base[None, :], v.shape[0], axis=0)
        out[:, free] = v
        return out

    values = objective.many(full(cands))
    order = np.argsort(values)
    best_v, best_c = cands[order[0]].copy(), float(values[order[0]])
    span = np.where(upper > lower, upper - lower, 1.0)
    for k in order[: 4 if d > 1 else 2]:
        found = minimize(lambda u: objective.one(full((lower + u * span)[None, :])[0]),
                         (cands[k] - lower) / span, method="L-BFGS-B", bounds=[(0.0, 1.0)] * d,
                         options={"ftol": 1e-13, "gtol": 1e-10, "maxiter": 500})
        v = lower + np.clip(found.x, 0.0, 1.0) * span
        c = objective.one(full(v[None, :])[0])
        if c < best_c:
            best_v, best_c = v, c
    z = base.copy()
    z[free] = best_v
    return z, best_c


def profile_crossing(profile: Callable[[float], float], start: float, bound: float, target: float,
                     sigma: float) -> float | None:
    """The value between `start` and `bound` where `profile` first reaches `target`, walking outwards in steps
    growing from sigma / 4 (a guess of the distance), or None when it stays below up to the bound."""
    direction = 1.0 if bound >= start else -1.0
    reach = abs(bound - start)
    if reach <= 0:
        return None
    sigma = min(max(abs(sigma), 1e-9 * max(1.0, abs(start))), reach)
    offsets = [sigma * f for f in (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)]
    while offsets[-1] < reach:
        offsets.append(offsets[-1] * 1.5)
    previous = start
    for offset in [o for o in offsets if o < reach] + [reach]:
        v = start + direction * offset
        if profile(float(v)) >= target:
            try:
                return float(brentq(lambda u: profile(u) - target, previous, float(v),
                                    xtol=1e-6 * sigma, rtol=1e-10))
            except ValueError:
                return float(v)
        previous = float(v)
    return None


def hessian(f: Callable[[np.ndarray], float], z: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Central-difference Hessian of f at z with per-coordinate steps."""
    n = z.size
    h = np.zeros((n, n))
    f0 = f(z)
    for i in range(n):
        for j in range(i, n):
            if i == j:
                e = np.zeros(n)
                e[i] = steps[i]
                h[i, i] = (f(z + e) - 2 * f0 + f(z - e)) / steps[i] ** 2
            else:
                ei, ej = np.zeros(n), np.zeros(n)
                ei[i], ej[j] = steps[i], steps[j]
                h[i, j] = h[j, i] = (f(z + ei + ej) - f(z + ei - ej) - f(z - ei + ej) + f(z - ei - ej)) / (
                    4 * steps[i] * steps[j])
    return h
