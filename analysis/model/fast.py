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
from labrig.analysis.model._dop853_step import (
    INTERPOLATOR_POWER,
    STAGE_TIMES,
    STAGES,
    dense_component,
    dense_state,
    dop853_dense,
)
from labrig.analysis.model._dop853_step import dop853_step as _step
from labrig.analysis.model.fast_flight import _A_EVENTS, _A_FIRST, _A_FLIGHT, _A_LIFT, _A_NEG, _A_NMIN, _A_XW, flight
from labrig.analysis.model.fast_laws import (
    _AW2,
    _CB,
    _G,
    _MUK,
    _OM,
    _PH,
    _R,
    _S0,
    _SB,
    _TB,
    EV_NONE,
    EV_NORMAL_ZERO,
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
    stick_margins,
    torque_rm,
    trig,
    watched,
)

# FMA contraction, reciprocal multiplies, no signed-zero care: ~1.5x faster, no loss of accuracy here. Every kernel
# also uses numba's error_model="numpy" (a division by zero gives inf or NaN, which the breakdown checks catch,
# instead of a zero test before every division: about 6 % faster, bit-identical).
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
#: Points of a step's continuous extension searched for a switch the detector saw inside a step whose end is clear.
DIP_SAMPLES = 16


@jit(fastmath=_FAST, error_model="numpy")
def _substep(r, sig, t, h, q, k1, K, Gw, C):
    """A step of arbitrary size h from t (G from the drive directly, not the table); Gw is scratch."""
    for i in range(_NS - 1):
        Gw[i] = gravity(t + _STAGE_TIMES[i] * h, C)
    return _step(r, sig, h, Gw, q, k1, K, C)


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _hermite(s, h, ya, da, yb, db):
    """Cubic Hermite interpolant at fraction s of a step h between (ya, da) and (yb, db): the cheap detector."""
    s2 = s * s
    s3 = s2 * s
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * ya + (s3 - 2.0 * s2 + s) * h * da
            + (3.0 * s2 - 2.0 * s3) * yb + (s3 - s2) * h * db)


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _hermite_event(kind, s, t, h, qa, ka, qb, kb, r, sig, C):
    """Event function on the step's cubic Hermite interpolant at fraction s (only the components it needs)."""
    if kind == EV_TIP_STOPS:
        return r * _hermite(s, h, qa[2], ka[2], qb[2], kb[2])
    phi = _hermite(s, h, qa[1], ka[1], qb[1], kb[1])
    w = _hermite(s, h, qa[3], ka[3], qb[3], kb[3])
    if kind == EV_NORMAL_ZERO:
        return -sig * torque_rm(phi, w, C)
    return event_of(kind, gravity(t + s * h, C), _hermite(s, h, qa[2], ka[2], qb[2], kb[2]), phi, w, r, sig, C)


@jit(fastmath=_FAST, inline="always", error_model="numpy")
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


@jit(fastmath=_FAST, error_model="numpy")
def _bracket(kind, t, h, q, k1, F, r, sig, from_zero, C):
    """Where event `kind` first turns non-positive on the step's continuous extension F, as a fraction of the step;
    2.0 if it does not (the dip the detector saw was its cubic interpolant's, not the step's).

    When the step's end is clear, the first of DIP_SAMPLES evenly spaced points where the event is not bounds the
    root (a root-finder started on [0, 1] would land on the end and skip the switch). Illinois' regula falsi to
    1e-12 of the step in at most 40 iterations, the last 4 bisections (about 10 are used). One call site of the
    event function (inlined), so the kernel stays small: the start, the end, the samples, then the iterations.
    """
    a, fa, b, fb = 0.0, 0.0, 1.0, 0.0
    x = 0.0
    stage = 0  # 0 start, 1 end, 2 dip samples, 3 regula falsi
    j, it, side = 0, 0, 0  # sample index, iteration, which end moved last (Illinois halves the other's value)
    while True:
        fx = _dense_event(kind, x, t, h, q, k1, F, r, sig, from_zero, C)
        if stage == 0:
            if fx <= 0.0:
                return 0.0
            fa, x, stage = fx, 1.0, 1
            continue
        if stage == 1:
            fb = fx
            if fb > 0.0:
                j, stage = 1, 2
                x = 1.0 / DIP_SAMPLES
                continue
            stage = 3
        elif stage == 2:
            if fx > 0.0:
                a, fa = x, fx
                j += 1
                if j == DIP_SAMPLES:
                    return 2.0
                x = j / DIP_SAMPLES
                continue
            b, fb, stage = x, fx, 3
        else:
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
            it += 1
            if b - a <= 1e-12 or fx == 0.0 or it >= 40:
                return b
        x = (a * fb - b * fa) / (fb - fa) if it < 36 else 0.5 * (a + b)
        if not (a < x < b):
            x = 0.5 * (a + b)


@jit(fastmath=_FAST, error_model="numpy")
def _start(C):
    """State, regime, sig, "tip from rest" and rhs at t = 0: rest at static equilibrium, tip at x_l = 0."""
    q = (0.0, 0.0, 0.0, 0.0)
    G0 = gravity(0.0, C)
    r = decide(G0, 0.0, 0.0, 2, C)
    sig = slip_sign(0.0, 0.0, C)
    return q, r, sig, r != STICK, rhs(r, sig, G0, q, C)


@jit(fastmath=_FAST, error_model="numpy")
def _phase_table(steps):
    """cos and sin of 2 pi (j + c_i) / M at the stage times c_i of step j of a grid of M steps per drive period,
    for each grid's M = steps[k]; grid k's rows start at offsets[k] (returned alongside).

    On a grid anchored at t0, G at stage i of step j is g + A w^2 cos(w t0 + phase + 2 pi (j + c_i) / M): one
    rotation of these by the anchor's phase. Rows come from the angle-addition recurrence (relative error
    about M * 1e-16), so a run pays 11 sincos per grid instead of one cos per stage and step.
    """
    offsets = np.zeros(steps.size + 1, dtype=np.int64)
    for k in range(steps.size):
        offsets[k + 1] = offsets[k] + steps[k]
    tc = np.empty((offsets[-1], _NS - 1))
    ts = np.empty((offsets[-1], _NS - 1))
    for k in range(steps.size):
        turn = 2.0 * math.pi / steps[k]
        cd, sd = math.cos(turn), math.sin(turn)
        for i in range(_NS - 1):
            c, s = math.cos(turn * _STAGE_TIMES[i]), math.sin(turn * _STAGE_TIMES[i])
            for j in range(steps[k]):
                tc[offsets[k] + j, i] = c
                ts[offsets[k] + j, i] = s
                c, s = c * cd - s * sd, s * cd + c * sd
    return tc, ts, offsets


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _grid_of(r, sig):
    """Which step grid regime r uses: 0 stick (and flight), 1 slip with mu > 0, 2 slip with mu < 0."""
    if r == STICK or r == FLIGHT:
        return 0
    return 1 if r * sig > 0.0 else 2


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _dips(kind, e0, em, e1, t, dt, q, k1, qb, kb, r, sig, C):
    """Whether event `kind` (value e0 at the step's start, em at its midpoint, e1 at its end) reaches <= 0 within
    the step.

    Besides the end and the midpoint, checks the minimum of the parabola through the three values when it lies
    inside the step at under half the smallest of them (on the step's cubic Hermite interpolant, like the
    midpoint): a brief, shallow dip between the samples is not missed.
    """
    if e1 <= 0.0 or em <= 0.0:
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


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _midpoint_values(r, t, dt, q, k1, qb, kb, sig, C):
    """The step's midpoint phi, phi' on its cubic Hermite interpolant and the values there of regime r's first two
    watched events."""
    phi = 0.5 * (q[1] + qb[1]) + 0.125 * dt * (k1[1] - kb[1])
    w = 0.5 * (q[3] + qb[3]) + 0.125 * dt * (k1[3] - kb[3])
    torque = torque_rm(phi, w, C)
    if r != STICK:  # the tip stops; N reaches 0 (not watched under the signed law)
        vl = 0.5 * (q[2] + qb[2]) + 0.125 * dt * (k1[2] - kb[2])
        return phi, w, r * vl, -sig * torque
    c, s = trig(phi, C[_CB], C[_SB])
    backward, forward, _normal = stick_margins(c, s, torque, gravity(t + 0.5 * dt, C) * s - C[_R] * w * w, C)
    return phi, w, backward, forward


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _contact_at(r, sig, G, phi, w, C):
    """N / m and sin theta in contact regime r at (phi, phi')."""
    c, s = trig(phi, C[_CB], C[_SB])
    torque = torque_rm(phi, w, C)
    if r == STICK:
        return s * (G * s - C[_R] * w * w) - c * torque, s
    return -torque / (c + C[_MUK] * r * sig * s), s


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _fired(r, e0a, e0b, ma, mb, ea, eb, ec, t, dt, q, k1, qb, kb, sig, C):
    """The watched events of regime r that fired in the step (see `_dips`); e0*, m* are the values at its start
    and midpoint."""
    kinds = watched(r, C)
    a, b, c = EV_NONE, EV_NONE, EV_NONE
    if kinds[0] != EV_NONE and _dips(kinds[0], e0a, ma, ea, t, dt, q, k1, qb, kb, r, sig, C):
        a = kinds[0]
    if kinds[1] != EV_NONE and _dips(kinds[1], e0b, mb, eb, t, dt, q, k1, qb, kb, r, sig, C):
        b = kinds[1]
    if kinds[2] != EV_NONE and ec <= 0.0:
        c = kinds[2]
    return a, b, c


@jit(fastmath=_FAST, error_model="numpy")
def _locate(fired, t, dt, q, k1, qb, kb, r, sig, from_zero, K, F, C):
    """(time, state, kind) of the earliest fired event, located on the step's 7th-order continuous extension;
    kind EV_NONE when none of them is real (see `_bracket`)."""
    dop853_dense(r, sig, t, dt, q, qb, kb, K, F, C)
    s_event = 2.0
    kind = EV_NONE
    for candidate in fired:
        if candidate != EV_NONE:
            s_c = _bracket(candidate, t, dt, q, k1, F, r, sig, from_zero, C)
            if s_c < s_event:
                s_event, kind = s_c, candidate
    if s_event > 1.0:  # no fired event is real
        return t + dt, qb, EV_NONE
    if s_event == 1.0:
        return t + dt, qb, kind
    if s_event <= 0.0:
        return t, q, kind
    qe = dense_state(F, q, s_event)
    return (t + s_event * dt if s_event < 1.0 else t + dt), qe, kind


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _record(acc, n0, nm, n1, sm, s1, dt, C):
    """Diagnostics over a step of length dt with N / m = n0, nm, n1 and sin theta = sm, s1 at its start, midpoint
    and end: min N from the parabola through the three, time with N < 0 by Simpson's weights, the lift."""
    low = min(min(n0, nm), n1)
    curve = 2.0 * (n0 - 2.0 * nm + n1)
    if curve > 0.0:
        slope = n1 - n0 - curve
        if 0.0 < -slope < 2.0 * curve:
            low = min(low, n0 - slope * slope / (4.0 * curve))
    acc[_A_NMIN] = min(acc[_A_NMIN], low)
    acc[_A_NEG] += dt * ((n0 < 0.0) + 4.0 * (nm < 0.0) + (n1 < 0.0)) * (1.0 / 6.0)
    acc[_A_LIFT] = max(acc[_A_LIFT], C[_R] * (max(sm, s1) - C[_S0]))


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def _record_step(acc, r, sig, t, dt, phi, w, n0, n1, s0, s1, C):
    """`_record` for a whole step; N and sin theta at its midpoint (phi, phi') are only worked out when the step
    could hold a new extreme or a sign change of N (both ends within half the record's size of it)."""
    nmin, lift = acc[_A_NMIN], acc[_A_LIFT]
    if (min(n0, n1) - nmin < 0.5 * abs(nmin) or (n0 < 0.0) != (n1 < 0.0) or not nmin < math.inf
            or C[_R] * (max(s0, s1) - C[_S0]) > lift - 0.5 * abs(lift)):
        nm, sm = _contact_at(r, sig, gravity(t + 0.5 * dt, C) if r == STICK else 0.0, phi, w, C)
        _record(acc, n0, nm, n1, sm, s1, dt, C)
    else:
        _record(acc, n0, 0.5 * (n0 + n1), n1, s1, s1, dt, C)


@jit(fastmath=_FAST, error_model="numpy")
def _new_acc(q, r, t_window, C):
    """Accumulators of a run (see fast_flight._A_*): window x, min N, max lift, N<0 time, events, first slip."""
    acc = np.zeros(7)
    acc[_A_XW] = body_x(q, C) if t_window <= 0.0 else math.nan
    acc[_A_NMIN] = math.inf
    acc[_A_LIFT] = C[_R] * (C[_SB] - C[_S0])
    acc[_A_FIRST] = 0.0 if r != STICK else -1.0
    return acc


@jit(fastmath=_FAST, nogil=True, error_model="numpy")
def run_speed(C, duration, t_window, steps, max_events, x_periods):
    """Integrate one drive frequency from rest at equilibrium (tip at 0) and measure the body's mean speed.

    `steps` holds the whole steps per drive period of each regime's grid (see `_grid_of`): a regime steps
    h = T / M on its own grid, fine enough for its own linear resonance and the drive, anchored where the
    regime began (G at the stages by rotating `_phase_table`). Fills x_periods[k] with the body x at t = k T
    (as many as it holds and the run reaches; a step that would cross such a time is cut there and the grid
    re-anchored). Returns (mean body speed over [t_window, duration] in m/s, min N / m,
    max(y - R sin theta0) in m, fraction of time with N < 0, status, first slip time in s (-1 if none),
    number of switches, time reached in s, flight fraction).
    """
    period = 2.0 * math.pi / C[_OM]
    tc, ts, offsets = _phase_table(steps)
    K = np.empty((_NS, 4))
    Gs = np.empty(_NS - 1)
    F = np.empty((_POWER, 4))
    q, r, sig, from_zero, k1 = _start(C)
    _k, normal_a, sin_a, e0a, e0b, _e, _d = rhs_ext(r, sig, gravity(0.0, C), q, C)
    acc = _new_acc(q, r, t_window, C)
    x_periods[0] = body_x(q, C)
    status = STATUS_OK
    t = 0.0
    g = _grid_of(r, sig)
    h = period / steps[g]
    t0, n, j = 0.0, 0, 0  # the grid's anchor, steps taken on it, and the step's row in the grid's period
    ga, gb = C[_AW2] * math.cos(C[_PH]), C[_AW2] * math.sin(C[_PH])  # A w^2 (cos, sin) of the anchor's phase
    k_next = 1  # the next drive period whose body x is wanted
    while t < duration:
        tb = t0 + (n + 1) * h
        on_grid = tb < duration * (1.0 - 1e-12)
        if not on_grid:
            tb = duration
        if k_next < x_periods.size and k_next * period < tb:
            tb, on_grid = k_next * period, False
        dt = tb - t
        if on_grid:
            row = offsets[g] + j
            for i in range(_NS - 1):
                Gs[i] = C[_G] + ga * tc[row, i] - gb * ts[row, i]
            Gb = Gs[_NS - 2]
            qb = _step(r, sig, dt, Gs, q, k1, K, C)
        else:
            Gb = gravity(tb, C)
            qb = _substep(r, sig, t, dt, q, k1, K, Gs, C)
        kb, normal_b, sin_b, ea, eb, ec, denominator = rhs_ext(r, sig, Gb, qb, C)
        if denominator <= 0.0:
            status = STATUS_BREAKDOWN
            break
        phi_m, w_m, ma, mb = _midpoint_values(r, t, dt, q, k1, qb, kb, sig, C)
        fired = _fired(r, e0a, e0b, ma, mb, ea, eb, ec, t, dt, q, k1, qb, kb, sig, C)
        te, qe, kind = tb, qb, EV_NONE
        if fired[0] != EV_NONE or fired[1] != EV_NONE or fired[2] != EV_NONE:
            te, qe, kind = _locate(fired, t, dt, q, k1, qb, kb, r, sig, from_zero, K, F, C)
        if kind == EV_NONE:
            if t < t_window <= tb:
                acc[_A_XW] = body_x(_substep(r, sig, t, t_window - t, q, k1, K, Gs, C), C)
            _record_step(acc, r, sig, t, dt, phi_m, w_m, normal_a, normal_b, sin_a, sin_b, C)
            q, k1, from_zero, t, e0a, e0b, normal_a, sin_a = qb, kb, False, tb, ea, eb, normal_b, sin_b
            if on_grid:
                n += 1
                j = j + 1 if j + 1 < steps[g] else 0
            elif k_next < x_periods.size and t == k_next * period:  # re-anchor at the period boundary
                x_periods[k_next] = body_x(q, C)
                k_next += 1
                t0, n, j = t, 0, 0
                ga, gb = C[_AW2] * math.cos(C[_PH]), C[_AW2] * math.sin(C[_PH])
            if not (0.0 < C[_TB] + q[1] < 0.5 * math.pi):
                status = STATUS_BREAKDOWN
                break
            continue
        if t < t_window <= te:
            acc[_A_XW] = body_x(qe if t_window == te else _substep(r, sig, t, t_window - t, q, k1, K, Gs, C), C)
        phase = C[_OM] * te + C[_PH]
        ga, gb = C[_AW2] * math.cos(phase), C[_AW2] * math.sin(phase)  # the next grid is anchored at te
        Ge = C[_G] + ga
        _k, normal_e, sin_e, _a, _b, _c, _d = rhs_ext(r, sig, Ge, qe, C)
        _record(acc, normal_a, 0.5 * (normal_a + normal_e), normal_e, sin_e, sin_e, te - t, C)
        t = te
        acc[_A_EVENTS] += 1
        if acc[_A_EVENTS] > max_events:
            status = STATUS_CHATTER
            break
        r, sig, q, from_zero = after_event(kind, r, sig, Ge, qe, C)
        if r != STICK and r != FLIGHT and acc[_A_FIRST] < 0.0:
            acc[_A_FIRST] = t
        if k_next < x_periods.size and t >= k_next * period:
            x_periods[k_next] = body_x(q, C)
            k_next += 1
        if r == FLIGHT:
            t, q, r, sig, from_zero = flight(t, q, duration, period / steps.max(), period, t_window, acc,
                                             x_periods, C)
            while k_next < x_periods.size and k_next * period <= t:
                k_next += 1
            phase = C[_OM] * t + C[_PH]
            ga, gb = C[_AW2] * math.cos(phase), C[_AW2] * math.sin(phase)
            Ge = C[_G] + ga
        if t >= duration:
            break
        g = _grid_of(r, sig)  # the new regime's grid, anchored here
        h = period / steps[g]
        t0, n, j = t, 0, 0
        k1, normal_a, sin_a, e0a, e0b, _e, _d = rhs_ext(r, sig, Ge, q, C)
    flown = acc[_A_FLIGHT] / duration
    if status != STATUS_OK:
        return (math.nan, acc[_A_NMIN], acc[_A_LIFT], acc[_A_NEG] / duration, status, acc[_A_FIRST],
                int(acc[_A_EVENTS]), t, flown)
    speed = (body_x(q, C) - acc[_A_XW]) / (duration - t_window)
    return (speed, acc[_A_NMIN], acc[_A_LIFT], acc[_A_NEG] / duration, status, acc[_A_FIRST],
            int(acc[_A_EVENTS]), t, flown)


@jit(fastmath=_FAST, error_model="numpy")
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
