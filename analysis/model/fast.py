"""Fast compiled engine for speed sweeps: a fixed-step 8th-order Runge-Kutta (DOP853) on a drive-locked grid.

It integrates the same model as the reference but in tip coordinates q = (x_l, phi, x_l', phi') with
phi = theta - theta_bar, so stick is the sub-case x_l' = 0 and "the tip stops" is the zero of one state
component. Steps are h = T_drive / M_r with M_r whole, so G(t) at every stage comes from a per-run table;
each regime r steps on its own such grid, sized for its own linear resonance (stick f_theta, slip f_yp or
f_yn), so the slow stick phases do not pay for the fast backward slip. Each step checks the contact law's
event functions at its end, at its midpoint and, where a parabola through the three suggests a dip, at its
minimum (on the step's cubic Hermite interpolant, so a brief excursion inside a step is not missed). A fired
event is located on DOP853's 7th-order continuous extension of the step, and the state there is taken from
it, so switching times carry nearly the integrator's own accuracy. What a regime integrates and what an event
does is the contact law's business (`fast_laws`); the unilateral law's flight phase is exact (`fast_flight`).
Only the mean speed, the body x at each drive period and diagnostics are returned, no time series.
"""

from __future__ import annotations

import math

import numpy as np

from labrig.analysis._jit import jit
from labrig.analysis.model._dop853_step import (INTERPOLATOR_POWER, STAGE_TIMES, STAGES, dense_component, dense_state,
                                                dop853_dense)
from labrig.analysis.model._dop853_step import dop853_step as _step
from labrig.analysis.model.fast_flight import _A_EVENTS, _A_FIRST, _A_FLIGHT, _A_LIFT, _A_NEG, _A_NMIN, _A_XW, flight
from labrig.analysis.model.fast_laws import (
    _OM,
    _R,
    _S0,
    _SB,
    _TB,
    EV_NONE,
    EV_TIP_STOPS,
    FLIGHT,
    STICK,
    after_event,
    body_x,
    decide,
    event_of,
    gravity,
    rhs,
    rhs_ext,
    slip_sign,
    watched,
)

# FMA contraction, reciprocal multiplies, no signed-zero care: ~1.5x faster, no loss of accuracy here.
_FAST = {"contract", "arcp", "nsz"}

STATUS_OK = 0
STATUS_BREAKDOWN = 1  # theta left (0, pi/2) or the backward-slip normal force diverged
STATUS_CHATTER = 2  # more switches than max_events (Zeno-like chattering)

# Dormand and Prince's 8th-order DOP853 (Hairer, Norsett and Wanner), coefficients as scipy ships them, written out
# by `dop853_codegen`: 12 stages, the last at the step's end (FSAL); only the 8th-order weights are used (fixed
# steps, no error control).
_NS = STAGES
_STAGE_TIMES = np.array(STAGE_TIMES)  # fractions of the step where G is needed (after t)
_POWER = INTERPOLATOR_POWER


@jit(fastmath=_FAST)
def _substep(r, sig, t, h, q, k1, K, Gw, C):
    """A step of arbitrary size h from t (G from the drive directly, not the table); Gw is scratch."""
    for i in range(_NS - 1):
        Gw[i] = gravity(t + _STAGE_TIMES[i] * h, C)
    return _step(r, sig, h, Gw, q, k1, K, C)


@jit(fastmath=_FAST)
def _hermite(s, h, ya, da, yb, db):
    """Cubic Hermite interpolant at fraction s of a step h between (ya, da) and (yb, db): the cheap detector."""
    s2 = s * s
    s3 = s2 * s
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * ya + (s3 - 2.0 * s2 + s) * h * da
            + (3.0 * s2 - 2.0 * s3) * yb + (s3 - s2) * h * db)



@jit(fastmath=_FAST)
def _hermite_event(kind, s, t, h, qa, ka, qb, kb, r, sig, C):
    """Event function on the step's cubic Hermite interpolant at fraction s."""
    vl = _hermite(s, h, qa[2], ka[2], qb[2], kb[2])
    phi = _hermite(s, h, qa[1], ka[1], qb[1], kb[1])
    w = _hermite(s, h, qa[3], ka[3], qb[3], kb[3])
    return event_of(kind, gravity(t + s * h, C), vl, phi, w, r, sig, C)


@jit(fastmath=_FAST)
def _dense_event(kind, s, t, h, q, k1, F, r, sig, from_zero, C):
    """Event function on the step's continuous extension at fraction s (only the components it needs)."""
    if kind == EV_TIP_STOPS:  # r x_l': only the tip velocity is needed
        if not from_zero:
            return r * dense_component(F, q, 2, s)
        if s <= 0.0:
            return r * h * k1[2]
        return r * (dense_component(F, q, 2, s) - q[2]) / s
    return event_of(kind, gravity(t + s * h, C), dense_component(F, q, 2, s), dense_component(F, q, 1, s),
                    dense_component(F, q, 3, s), r, sig, C)


@jit(fastmath=_FAST)
def _bracket(kind, t, h, q, k1, F, r, sig, from_zero, C):
    """Where event `kind` first turns non-positive on the step's continuous extension F, as a fraction of the step:
    Illinois' regula falsi to 1e-9 of the step, at most 14 evaluations (the last 4 bisections; about 8 are used)."""
    a = 0.0
    fa = _dense_event(kind, 0.0, t, h, q, k1, F, r, sig, from_zero, C)
    if fa <= 0.0:
        return 0.0
    b = 1.0
    fb = _dense_event(kind, 1.0, t, h, q, k1, F, r, sig, from_zero, C)
    side = 0  # which end moved last (Illinois halves the value kept at the other)
    for it in range(14):
        x = (a * fb - b * fa) / (fb - fa) if it < 10 else 0.5 * (a + b)
        if not (a < x < b):
            x = 0.5 * (a + b)
        fx = _dense_event(kind, x, t, h, q, k1, F, r, sig, from_zero, C)
        if fx > 0.0:
            a, fa = x, fx
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb = x, fx
            if side == -1:
                fa *= 0.5
            side = -1
        if b - a <= 1e-9:
            break
    return b


@jit(fastmath=_FAST)
def _start(C):
    """State, regime, sig, "tip from rest" and rhs at t = 0: rest at static equilibrium, tip at x_l = 0."""
    q = (0.0, 0.0, 0.0, 0.0)
    G0 = gravity(0.0, C)
    r = decide(G0, 0.0, 0.0, 2, C)
    sig = slip_sign(0.0, 0.0, C)
    return q, r, sig, r != STICK, rhs(r, sig, G0, q, C)


@jit(fastmath=_FAST)
def _gravity_table(period, steps, C):
    """G at the five non-trivial stage times of each step of a drive period, for each grid of `steps`.

    Grid k has steps[k] steps per period; its rows start at offsets[k] (returned alongside).
    """
    offsets = np.zeros(steps.size + 1, dtype=np.int64)
    for k in range(steps.size):
        offsets[k + 1] = offsets[k] + steps[k]
    table = np.empty((offsets[-1], _NS - 1))
    for k in range(steps.size):
        h = period / steps[k]
        for j in range(steps[k]):
            for i in range(_NS - 1):
                table[offsets[k] + j, i] = gravity((j + _STAGE_TIMES[i]) * h, C)
    return table, offsets


@jit(fastmath=_FAST)
def _grid_of(r, sig):
    """Which step grid regime r uses: 0 stick (and flight), 1 slip with mu > 0, 2 slip with mu < 0."""
    if r == STICK or r == FLIGHT:
        return 0
    return 1 if r * sig > 0.0 else 2


@jit(fastmath=_FAST)
def _dips(kind, e0, e1, t, dt, q, k1, qb, kb, r, sig, C):
    """Whether event `kind` (value e0 at the step's start, e1 at its end) reaches <= 0 within the step.

    Checks the end, the midpoint and, when the parabola through the three values has its minimum inside
    the step at under half the smallest of them, that minimum (all on the step's cubic Hermite
    interpolant): a brief, shallow dip between the samples is not missed.
    """
    if e1 <= 0.0:
        return True
    em = _hermite_event(kind, 0.5, t, dt, q, k1, qb, kb, r, sig, C)
    if em <= 0.0:
        return True
    if not e0 > 0.0:
        return False
    c = 2.0 * (e0 - 2.0 * em + e1)
    if c <= 0.0:
        return False
    b = e1 - e0 - c
    s = -b / (2.0 * c)
    if not (0.0 < s < 1.0) or e0 - b * b / (4.0 * c) >= 0.5 * min(em, min(e0, e1)):
        return False
    return _hermite_event(kind, s, t, dt, q, k1, qb, kb, r, sig, C) <= 0.0


@jit(fastmath=_FAST)
def _fired(r, e0a, e0b, ea, eb, ec, t, dt, q, k1, qb, kb, sig, C):
    """The watched events of regime r that fired in the step (see `_dips`); e0* are the values at its start."""
    kinds = watched(r, C)
    a, b, c = EV_NONE, EV_NONE, EV_NONE
    if kinds[0] != EV_NONE and _dips(kinds[0], e0a, ea, t, dt, q, k1, qb, kb, r, sig, C):
        a = kinds[0]
    if kinds[1] != EV_NONE and _dips(kinds[1], e0b, eb, t, dt, q, k1, qb, kb, r, sig, C):
        b = kinds[1]
    if kinds[2] != EV_NONE and ec <= 0.0:
        c = kinds[2]
    return a, b, c


@jit(fastmath=_FAST)
def _locate(fired, t, dt, q, k1, qb, kb, r, sig, from_zero, K, F, C):
    """(time, state, kind) of the earliest fired event, located on the step's 7th-order continuous extension."""
    dop853_dense(r, sig, t, dt, q, qb, kb, K, F, C)
    s_event = 2.0
    kind = EV_NONE
    for candidate in fired:
        if candidate != EV_NONE:
            s_c = _bracket(candidate, t, dt, q, k1, F, r, sig, from_zero, C)
            if s_c < s_event:
                s_event, kind = s_c, candidate
    if s_event >= 1.0:
        return t + dt, qb, kind
    if s_event <= 0.0:
        return t, q, kind
    qe = dense_state(F, q, s_event)
    return (t + s_event * dt if s_event < 1.0 else t + dt), qe, kind


@jit(fastmath=_FAST)
def _record(acc, normal, sin_theta, dt, C):
    """Diagnostics over a stretch of contact of length dt ending with N / m = normal."""
    acc[_A_NMIN] = min(acc[_A_NMIN], normal)
    if normal < 0.0:
        acc[_A_NEG] += dt
    acc[_A_LIFT] = max(acc[_A_LIFT], C[_R] * (sin_theta - C[_S0]))


@jit(fastmath=_FAST)
def _at_grid(n, M, q, x_periods, C):
    """Store the body x when step n ends a drive period."""
    if n % M == 0 and n // M < x_periods.size:
        x_periods[n // M] = body_x(q, C)


@jit(fastmath=_FAST)
def _grid_index(t, h):
    """Index of the grid step that contains t (t == n h starts step n)."""
    n = int(t / h)
    if (n + 1) * h <= t:
        n += 1
    return n


@jit(fastmath=_FAST)
def _new_acc(q, r, t_window, C):
    """Accumulators of a run (see fast_flight._A_*): window x, min N, max lift, N<0 time, events, first slip."""
    acc = np.zeros(7)
    acc[_A_XW] = body_x(q, C) if t_window <= 0.0 else math.nan
    acc[_A_NMIN] = math.inf
    acc[_A_LIFT] = C[_R] * (C[_SB] - C[_S0])
    acc[_A_FIRST] = 0.0 if r != STICK else -1.0
    return acc


@jit(fastmath=_FAST)
def run_speed(C, duration, t_window, steps, max_events, x_periods):
    """Integrate one drive frequency from rest at equilibrium (tip at 0) and measure the body's mean speed.

    `steps` holds the whole steps per drive period of each regime's grid (see `_grid_of`): a regime steps on
    its own drive-locked grid, fine enough for its own linear resonance and the drive; after a switch the
    run joins the new regime's grid at its next point. Fills x_periods[k] with the body x at t = k T (as
    many as it holds and the run reaches). Returns (mean body speed over [t_window, duration] in m/s,
    min N / m, max(y - R sin theta0) in m, fraction of time with N < 0, status, first slip time in s (-1 if
    none), number of switches, time reached in s, flight fraction).
    """
    period = 2.0 * math.pi / C[_OM]
    table, offsets = _gravity_table(period, steps, C)
    K = np.empty((_NS, 4))
    Gw = np.empty(_NS - 1)
    F = np.empty((_POWER, 4))
    q, r, sig, from_zero, k1 = _start(C)
    _k, _n, _s, e0a, e0b, _e, _d = rhs_ext(r, sig, gravity(0.0, C), q, C)
    acc = _new_acc(q, r, t_window, C)
    x_periods[0] = body_x(q, C)
    status = STATUS_OK
    t = 0.0
    g = _grid_of(r, sig)
    M = steps[g]
    h = period / M
    n_steps = int(math.ceil(duration / h - 1e-9))
    n = 0
    while n < n_steps:
        last = n + 1 >= n_steps
        tb = duration if last else (n + 1) * h
        dt = tb - t
        if t == n * h and not last:
            j = offsets[g] + n % M
            Gb = table[j, _NS - 2]
            qb = _step(r, sig, dt, table[j], q, k1, K, C)
        else:
            Gb = gravity(tb, C)
            qb = _substep(r, sig, t, dt, q, k1, K, Gw, C)
        kb, normal_b, sin_b, ea, eb, ec, denominator = rhs_ext(r, sig, Gb, qb, C)
        if denominator <= 0.0:
            status = STATUS_BREAKDOWN
            break
        fired = _fired(r, e0a, e0b, ea, eb, ec, t, dt, q, k1, qb, kb, sig, C)
        if fired[0] == EV_NONE and fired[1] == EV_NONE and fired[2] == EV_NONE:
            if t < t_window <= tb:
                acc[_A_XW] = body_x(_substep(r, sig, t, t_window - t, q, k1, K, Gw, C), C)
            _record(acc, normal_b, sin_b, dt, C)
            q, k1, from_zero, t, e0a, e0b = qb, kb, False, tb, ea, eb
            n += 1
            _at_grid(n, M, q, x_periods, C)
            if not (0.0 < C[_TB] + q[1] < 0.5 * math.pi):
                status = STATUS_BREAKDOWN
                break
            continue
        te, qe, kind = _locate(fired, t, dt, q, k1, qb, kb, r, sig, from_zero, K, F, C)
        if t < t_window <= te:
            acc[_A_XW] = body_x(qe if t_window == te else _substep(r, sig, t, t_window - t, q, k1, K, Gw, C), C)
        Ge = gravity(te, C)
        _k, normal_e, sin_e, _a, _b, _c, _d = rhs_ext(r, sig, Ge, qe, C)
        _record(acc, normal_e, sin_e, te - t, C)
        t = te
        acc[_A_EVENTS] += 1
        if acc[_A_EVENTS] > max_events:
            status = STATUS_CHATTER
            break
        r, sig, q, from_zero = after_event(kind, r, sig, Ge, qe, C)
        if r != STICK and r != FLIGHT and acc[_A_FIRST] < 0.0:
            acc[_A_FIRST] = t
        if t >= tb:
            _at_grid(n + 1, M, q, x_periods, C)
        if r == FLIGHT:
            t, q, r, sig, from_zero = flight(t, q, duration, period / steps.max(), period, t_window, acc,
                                             x_periods, C)
        if t >= duration:
            break
        g = _grid_of(r, sig)
        M = steps[g]
        h = period / M
        n_steps = int(math.ceil(duration / h - 1e-9))
        n = _grid_index(t, h)
        k1, _n, _s, e0a, e0b, _e, _d = rhs_ext(r, sig, gravity(t, C), q, C)
    flown = acc[_A_FLIGHT] / duration
    if status != STATUS_OK:
        return (math.nan, acc[_A_NMIN], acc[_A_LIFT], acc[_A_NEG] / duration, status, acc[_A_FIRST],
                int(acc[_A_EVENTS]), t, flown)
    speed = (body_x(q, C) - acc[_A_XW]) / (duration - t_window)
    return (speed, acc[_A_NMIN], acc[_A_LIFT], acc[_A_NEG] / duration, status, acc[_A_FIRST],
            int(acc[_A_EVENTS]), t, flown)


@jit(fastmath=_FAST)
def run_constants(base, amplitude, omega, sign, phase):
    """The constants tuple C of one run from `base_constants` and the drive (see the index names above)."""
    aw = amplitude * omega * omega
    return (base[0], base[1], base[2], base[3], base[4], base[5], base[6], base[7], 1e-9 * (base[8] + aw),
            base[8], -sign * aw, omega, phase, base[9], base[10], base[11], base[12])


def base_constants(mass: float, leg_length: float, theta0: float, kappa: float, mu_s: float, mu_k: float,
                   g: float, damping: float, delta_bar: float, law: int) -> np.ndarray:
    """Drive-independent constants of a robot; `delta_bar` is theta_bar - theta0 at static equilibrium."""
    theta_bar = theta0 + delta_bar
    return np.array([leg_length, kappa / (mass * leg_length), damping / (mass * leg_length), delta_bar,
                     math.cos(theta_bar), math.sin(theta_bar), mu_k, mu_s, g, float(law),
                     math.sin(theta0), theta_bar, 1.0 / leg_length])
