"""Fast compiled engine for speed sweeps: a fixed-step 5th-order Runge-Kutta on a drive-locked grid.

It integrates the same model as the reference but in tip coordinates q = (x_l, phi, x_l', phi') with
phi = theta - theta_bar, so stick is the sub-case x_l' = 0 and "the tip stops" is the zero of one state
component. Steps are h = T_drive / M with M whole, so G(t) at every stage comes from a per-run table. Each
step checks the event functions at its end; a sign change is bracketed on the step's cubic Hermite
interpolant and then polished on a true Runge-Kutta sub-step from the step's start, so switching times carry
the integrator's own accuracy. Only the mean speed and diagnostics are returned, no time series.
"""

from __future__ import annotations

import math

import numpy as np

from labrig.analysis.model._jit import jit

# FMA contraction, reciprocal multiplies, no signed-zero care: ~1.5x faster, no loss of accuracy here.
_FAST = {"contract", "arcp", "nsz"}

STATUS_OK = 0
STATUS_BREAKDOWN = 1  # theta left (0, pi/2) or the backward-slip normal force diverged
STATUS_CHATTER = 2  # more switches than max_events (Zeno-like chattering)

# Indices into the constants tuple C built by `run_constants`.
_R, _KM, _ZM, _DB, _CB, _SB, _MUK, _MUS, _TOL, _G, _AW2, _OM, _PH, _ABS, _S0, _TB, _IR = range(17)

# Tsitouras' 5(4) pair (FSAL: the 7th stage is the rhs at the step's end); only the 5th-order weights are used.
_C2, _C3, _C4, _C5 = 0.161, 0.327, 0.9, 0.9800255409045097
_A21 = 0.161
_A31, _A32 = -0.008480655492356989, 0.335480655492357
_A41, _A42, _A43 = 2.897153057105493, -6.359448489975075, 4.3622954328695815
_A51, _A52, _A53, _A54 = 5.325864828439257, -11.748883564062828, 7.4955393428898365, -0.09249506636175525
_A61, _A62, _A63, _A64, _A65 = (5.86145544294642, -12.92096931784711, 8.159367898576159, -0.071584973281401,
                                -0.028269050394068383)
_B1, _B2, _B3, _B4, _B5, _B6 = (0.09646076681806523, 0.01, 0.4798896504144996, 1.379008574103742,
                                -3.290069515436081, 2.324710524099774)
_STAGE_TIMES = (0.0, _C2, _C3, _C4, _C5, 1.0)  # fractions of the step where G is needed


@jit(fastmath=_FAST)
def _trig(phi, cb, sb):
    """cos and sin of theta_bar + phi; short series for the (usual) tiny phi avoid two libm calls."""
    p2 = phi * phi
    if p2 < 1e-6:  # |phi| < 1e-3 rad: dropped terms are below 1e-21
        sp = phi * (1.0 - p2 * (1.0 / 6.0) + (p2 * p2) * (1.0 / 120.0))
        cp = 1.0 - p2 * 0.5 + (p2 * p2) * (1.0 / 24.0)
    elif p2 < 4e-4:  # |phi| < 0.02 rad
        sp = phi * (1.0 - p2 / 6.0 * (1.0 - p2 / 20.0 * (1.0 - p2 / 42.0 * (1.0 - p2 / 72.0))))
        cp = 1.0 - p2 / 2.0 * (1.0 - p2 / 12.0 * (1.0 - p2 / 30.0 * (1.0 - p2 / 56.0)))
    else:
        sp = math.sin(phi)
        cp = math.cos(phi)
    return cb * cp - sb * sp, sb * cp + cb * sp


@jit(fastmath=_FAST)
def _gravity(t, C):
    return C[_G] + C[_AW2] * math.cos(C[_OM] * t + C[_PH])


@jit(fastmath=_FAST)
def _rhs(r, sig, G, q, C):
    """Time derivative of q in regime r (0 stick, +-1 tip sliding forward/backward); sig is sign(N) for "abs"."""
    vl, phi, w = q[2], q[1], q[3]
    c, s = _trig(phi, C[_CB], C[_SB])
    torque = C[_KM] * (phi + C[_DB]) + C[_ZM] * w  # tau / (m R)
    if r == 0:
        return 0.0, w, 0.0, -(G * c + torque) * C[_IR]
    mu = C[_MUK] * r * sig
    denominator = c + mu * s
    inv = 1.0 / (c * denominator)
    normal = -torque * c * inv  # N / m
    inv_c = denominator * inv
    rw2 = C[_R] * w * w
    f_stick = c * (G * s - rw2) + s * torque  # friction that would hold the tip, / m
    return vl, w, (-mu * normal - f_stick) * inv_c * inv_c, (normal - G + s * rw2) * inv_c * C[_IR]


@jit(fastmath=_FAST)
def _stick_margins(c, s, torque, load, C):
    """Stick -> slip event functions (backward, forward) and the stick normal force / m.

    Slip in a direction starts when its margin reaches zero: the static limit is exceeded and the slip
    equations would move the tip that way (the second term; it only matters for N < 0 or mu_s < mu_k).
    """
    f = c * load + s * torque
    normal = s * load - c * torque
    if C[_ABS] > 0.5:
        bearing = abs(normal)
        sig = -1.0 if torque > 0.0 else 1.0
    else:
        bearing = normal
        sig = 1.0
    backward = C[_MUS] * bearing - f
    forward = C[_MUS] * bearing + f
    if backward <= -C[_TOL] or forward <= -C[_TOL]:
        mu = C[_MUK] * sig
        backward = max(backward, -mu * torque / (c - mu * s) - f)
        forward = max(forward, f - mu * torque / (c + mu * s))
    return backward + C[_TOL], forward + C[_TOL], normal


@jit(fastmath=_FAST)
def _margins(G, phi, w, C):
    """`_stick_margins` at a state."""
    c, s = _trig(phi, C[_CB], C[_SB])
    torque = C[_KM] * (phi + C[_DB]) + C[_ZM] * w
    return _stick_margins(c, s, torque, G * s - C[_R] * w * w, C)


@jit(fastmath=_FAST)
def _rhs_ext(r, sig, G, q, C):
    """rhs at a step's end plus what the step check needs, sharing one trig evaluation.

    Returns (derivative, N / m, sin theta, event a, event b, slip denominator); events are the stick
    margins (backward, forward) or, in slip, r x_l' and -sig tau (the latter only meaningful for "abs").
    """
    vl, phi, w = q[2], q[1], q[3]
    c, s = _trig(phi, C[_CB], C[_SB])
    torque = C[_KM] * (phi + C[_DB]) + C[_ZM] * w
    rw2 = C[_R] * w * w
    load = G * s - rw2
    if r == 0:
        backward, forward, normal = _stick_margins(c, s, torque, load, C)
        return (0.0, w, 0.0, -(G * c + torque) * C[_IR]), normal, s, backward, forward, 1.0
    mu = C[_MUK] * r * sig
    denominator = c + mu * s
    inv = 1.0 / (c * denominator)
    normal = -torque * c * inv
    inv_c = denominator * inv
    f_stick = c * load + s * torque
    k = (vl, w, (-mu * normal - f_stick) * inv_c * inv_c, (normal - G + s * rw2) * inv_c * C[_IR])
    return k, normal, s, r * vl, -sig * torque, denominator


@jit(fastmath=_FAST)
def _axpy(q, h, a1, k1, a2, k2, a3, k3, a4, k4, a5, k5, a6, k6):
    """q + h * sum(a_i k_i) for 4-tuples."""
    return (q[0] + h * (a1 * k1[0] + a2 * k2[0] + a3 * k3[0] + a4 * k4[0] + a5 * k5[0] + a6 * k6[0]),
            q[1] + h * (a1 * k1[1] + a2 * k2[1] + a3 * k3[1] + a4 * k4[1] + a5 * k5[1] + a6 * k6[1]),
            q[2] + h * (a1 * k1[2] + a2 * k2[2] + a3 * k3[2] + a4 * k4[2] + a5 * k5[2] + a6 * k6[2]),
            q[3] + h * (a1 * k1[3] + a2 * k2[3] + a3 * k3[3] + a4 * k4[3] + a5 * k5[3] + a6 * k6[3]))


@jit(fastmath=_FAST)
def _step(r, sig, h, G2, G3, G4, G5, G6, q, k1, C):
    """One Tsit5 step of size h from q (rhs k1); G2..G6 are G at the stage times; returns the new state."""
    z = (0.0, 0.0, 0.0, 0.0)
    k2 = _rhs(r, sig, G2, _axpy(q, h, _A21, k1, 0.0, z, 0.0, z, 0.0, z, 0.0, z, 0.0, z), C)
    k3 = _rhs(r, sig, G3, _axpy(q, h, _A31, k1, _A32, k2, 0.0, z, 0.0, z, 0.0, z, 0.0, z), C)
    k4 = _rhs(r, sig, G4, _axpy(q, h, _A41, k1, _A42, k2, _A43, k3, 0.0, z, 0.0, z, 0.0, z), C)
    k5 = _rhs(r, sig, G5, _axpy(q, h, _A51, k1, _A52, k2, _A53, k3, _A54, k4, 0.0, z, 0.0, z), C)
    k6 = _rhs(r, sig, G6, _axpy(q, h, _A61, k1, _A62, k2, _A63, k3, _A64, k4, _A65, k5, 0.0, z), C)
    return _axpy(q, h, _B1, k1, _B2, k2, _B3, k3, _B4, k4, _B5, k5, _B6, k6)


@jit(fastmath=_FAST)
def _substep(r, sig, t, h, q, k1, C):
    """A step of arbitrary size h from t (G from the drive directly, not the table)."""
    return _step(r, sig, h, _gravity(t + _C2 * h, C), _gravity(t + _C3 * h, C), _gravity(t + _C4 * h, C),
                 _gravity(t + _C5 * h, C), _gravity(t + h, C), q, k1, C)


@jit(fastmath=_FAST)
def _hermite(s, h, ya, da, yb, db):
    s2 = s * s
    s3 = s2 * s
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * ya + (s3 - 2.0 * s2 + s) * h * da
            + (3.0 * s2 - 2.0 * s3) * yb + (s3 - s2) * h * db)


@jit(fastmath=_FAST)
def _event_at(kind, t, q, r, sig, from_zero, s, C):
    """Event function `kind` at state q (time t, fraction s of the step); positive means "no switch yet".

    kind 0/1: stick backward/forward margin; 2: tip velocity times r; 3: -sig tau (sign of N, "abs" only).
    With `from_zero` the tip velocity started the step at an exact zero, which is divided out (by s) so the
    root found is the return to zero, not the start.
    """
    if kind == 2:
        return r * q[2] / s if from_zero else r * q[2]
    if kind == 3:
        return -sig * (C[_KM] * (q[1] + C[_DB]) + C[_ZM] * q[3])
    backward, forward, _normal = _margins(_gravity(t, C), q[1], q[3], C)
    return backward if kind == 0 else forward


@jit(fastmath=_FAST)
def _hermite_event(kind, s, t, h, qa, ka, qb, kb, r, sig, from_zero, C):
    """Event function on the step's cubic Hermite interpolant at fraction s (only the components it needs)."""
    if kind == 2:
        if from_zero:
            if s <= 0.0:
                return r * h * ka[2]
            return r * _hermite(s, h, qa[2], ka[2], qb[2], kb[2]) / s
        return r * _hermite(s, h, qa[2], ka[2], qb[2], kb[2])
    phi = _hermite(s, h, qa[1], ka[1], qb[1], kb[1])
    w = _hermite(s, h, qa[3], ka[3], qb[3], kb[3])
    if kind == 3:
        return -sig * (C[_KM] * (phi + C[_DB]) + C[_ZM] * w)
    backward, forward, _normal = _margins(_gravity(t + s * h, C), phi, w, C)
    return backward if kind == 0 else forward


@jit(fastmath=_FAST)
def _bracket(kind, t, h, qa, ka, qb, kb, r, sig, from_zero, C):
    """(s, slope): where event `kind` first turns non-positive on the interpolant (Illinois), and its slope."""
    a = 0.0
    fa = _hermite_event(kind, 0.0, t, h, qa, ka, qb, kb, r, sig, from_zero, C)
    if fa <= 0.0:
        return 0.0, 0.0
    b = 1.0
    fb = _hermite_event(kind, 1.0, t, h, qa, ka, qb, kb, r, sig, from_zero, C)
    # Secant slope through the latest unweighted values on either side (Illinois halves the stale one).
    ga, gb = fa, fb
    side = 0
    for it in range(120):
        x = (a * fb - b * fa) / (fb - fa) if it < 60 else 0.5 * (a + b)
        if not (a < x < b):
            x = 0.5 * (a + b)
        fx = _hermite_event(kind, x, t, h, qa, ka, qb, kb, r, sig, from_zero, C)
        if fx > 0.0:
            a, fa, ga = x, fx, fx
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b, fb, gb = x, fx, fx
            if side == -1:
                fa *= 0.5
            side = -1
        if b - a <= 1e-9:  # `_polish` takes it from here
            break
    return b, (gb - ga) / (b - a)


@jit(fastmath=_FAST)
def _polish(kind, t, h, s, slope, q, k1, r, sig, from_zero, C):
    """Refine the interpolant's root s with one true sub-step; returns (s, state at s).

    The event function is evaluated on the sub-step's exact state at s, the root is corrected with the
    interpolant's slope, and the state is carried to the corrected root with one Euler step: the correction
    is ~1e-5 of a step, so the Euler error (its square) is far below the integrator's own.
    """
    q1 = _substep(r, sig, t, s * h, q, k1, C)
    if not slope < 0.0:
        return s, q1
    shift = -_event_at(kind, t + s * h, q1, r, sig, from_zero, s, C) / slope
    if not (0.0 < s + shift <= 1.0) or abs(shift) > 1e-3:
        return s, q1
    d = _rhs(r, sig, _gravity(t + s * h, C), q1, C)
    dt = shift * h
    return s + shift, (q1[0] + dt * d[0], q1[1] + dt * d[1], q1[2] + dt * d[2], q1[3] + dt * d[3])


@jit(fastmath=_FAST)
def _decide(G, phi, w, ended, C):
    """Regime from rest (tip velocity zero) at this state; `ended` is the slip that just stopped."""
    backward, forward, _normal = _margins(G, phi, w, C)
    if backward > 0.0 and forward > 0.0:
        return 0
    choice = -1 if backward <= forward else 1
    return 0 if choice == ended else choice


@jit(fastmath=_FAST)
def _abs_sign(phi, w, C):
    return -1.0 if C[_KM] * (phi + C[_DB]) + C[_ZM] * w > 0.0 else 1.0


@jit(fastmath=_FAST)
def run_speed(C, duration, t_window, steps_per_cycle, max_events):
    """Integrate one drive frequency from rest at equilibrium (tip at 0) and measure the body's mean speed.

    Returns (mean body speed over [t_window, duration] in m/s, min N / m, max(y - R sin theta0) in m,
    fraction of time with N < 0, status, first slip time in s (-1 if none), number of switches).
    """
    R = C[_R]
    M = steps_per_cycle
    h = 2.0 * math.pi / C[_OM] / M
    n_steps = int(math.ceil(duration / h - 1e-9))
    table = np.empty((M, 5))
    for j in range(M):
        for i in range(5):
            table[j, i] = _gravity((j + _STAGE_TIMES[i + 1]) * h, C)
    use_abs = C[_ABS] > 0.5

    t = 0.0
    q = (0.0, 0.0, 0.0, 0.0)
    G0 = _gravity(0.0, C)
    r = _decide(G0, 0.0, 0.0, 2, C)
    sig = _abs_sign(0.0, 0.0, C) if use_abs else 1.0
    first_slip = 0.0 if r != 0 else -1.0
    from_zero = r != 0
    k1 = _rhs(r, sig, G0, q, C)

    x_window = R * C[_CB] if t_window <= 0.0 else math.nan
    n_min = math.inf
    lift_max = R * (C[_SB] - C[_S0])
    negative_time = 0.0
    n_events = 0
    status = STATUS_OK
    n = 0
    j = 0  # n modulo M: index of the step within the drive cycle
    while n < n_steps:
        last = n + 1 >= n_steps
        tb = duration if last else (n + 1) * h
        dt = tb - t
        if t == n * h and not last:
            Gb = table[j, 4]
            qb = _step(r, sig, dt, table[j, 0], table[j, 1], table[j, 2], table[j, 3], Gb, q, k1, C)
        else:
            Gb = _gravity(tb, C)
            qb = _substep(r, sig, t, dt, q, k1, C)
        kb, normal_b, sin_b, event_a, event_b, denominator = _rhs_ext(r, sig, Gb, qb, C)
        if denominator <= 0.0:
            status = STATUS_BREAKDOWN
            break
        kind_a = -1
        kind_b = -1
        if event_a <= 0.0:
            kind_a = 0 if r == 0 else 2
        if event_b <= 0.0 and (r == 0 or use_abs):
            kind_b = 1 if r == 0 else 3

        if kind_a < 0 and kind_b < 0:
            if t < t_window <= tb:
                qw = _substep(r, sig, t, t_window - t, q, k1, C)
                x_window = qw[0] + R * _trig(qw[1], C[_CB], C[_SB])[0]
            q = qb
            k1 = kb
            from_zero = False
            t = tb
            n += 1
            j += 1
            if j == M:
                j = 0
            theta = C[_TB] + q[1]
            if not (0.0 < theta < 0.5 * math.pi):
                status = STATUS_BREAKDOWN
                break
            n_min = min(n_min, normal_b)
            if normal_b < 0.0:
                negative_time += dt
            lift_max = max(lift_max, R * (sin_b - C[_S0]))
            continue

        # Locate the earliest event: bracket on the interpolant, then polish on true sub-steps.
        s_event = 2.0
        slope = 0.0
        kind = -1
        for candidate in (kind_a, kind_b):
            if candidate >= 0:
                s_c, slope_c = _bracket(candidate, t, dt, q, k1, qb, kb, r, sig, from_zero, C)
                if s_c < s_event:
                    s_event, slope, kind = s_c, slope_c, candidate
        if s_event >= 1.0:
            te = tb
            qe = qb
        elif s_event <= 0.0:
            te = t
            qe = q
        else:
            s_event, qe = _polish(kind, t, dt, s_event, slope, q, k1, r, sig, from_zero, C)
            te = t + s_event * dt if s_event < 1.0 else tb
        if t < t_window <= te:
            qw = qe if t_window == te else _substep(r, sig, t, t_window - t, q, k1, C)
            x_window = qw[0] + R * _trig(qw[1], C[_CB], C[_SB])[0]
        Ge = _gravity(te, C)
        _k, normal_e, sin_e, _a, _b, _d = _rhs_ext(r, sig, Ge, qe, C)
        n_min = min(n_min, normal_e)
        if normal_e < 0.0:
            negative_time += te - t
        lift_max = max(lift_max, R * (sin_e - C[_S0]))
        t = te
        n_events += 1
        if n_events > max_events:
            status = STATUS_CHATTER
            break
        if kind == 3:  # N changed sign under "abs": same slip, other friction branch
            sig = -sig
            q = qe
            from_zero = False
        else:
            if kind == 2:
                new = _decide(Ge, qe[1], qe[3], r, C)
            else:
                new = -1 if kind == 0 else 1
            if new != 0 and first_slip < 0.0:
                first_slip = t
            q = (qe[0], qe[1], 0.0, qe[3])
            from_zero = new != 0
            if use_abs and new != 0:
                sig = _abs_sign(q[1], q[3], C)
            r = new
        k1 = _rhs(r, sig, Ge, q, C)
        if t >= tb:
            n += 1
            j += 1
            if j == M:
                j = 0

    if status != STATUS_OK:
        return math.nan, n_min, lift_max, negative_time / duration, status, first_slip, n_events
    x_end = q[0] + R * _trig(q[1], C[_CB], C[_SB])[0]
    speed = (x_end - x_window) / (duration - t_window)
    return speed, n_min, lift_max, negative_time / duration, status, first_slip, n_events


@jit(fastmath=_FAST)
def run_constants(base, amplitude, omega, sign, phase):
    """The constants tuple C of one run from `base_constants` and the drive (see the index names above)."""
    aw = amplitude * omega * omega
    return (base[0], base[1], base[2], base[3], base[4], base[5], base[6], base[7], 1e-9 * (base[8] + aw),
            base[8], -sign * aw, omega, phase, base[9], base[10], base[11], base[12])


def base_constants(mass: float, leg_length: float, theta0: float, kappa: float, mu_s: float, mu_k: float,
                   g: float, damping: float, delta_bar: float, use_abs: bool) -> np.ndarray:
    """Drive-independent constants of a robot; `delta_bar` is theta_bar - theta0 at static equilibrium."""
    theta_bar = theta0 + delta_bar
    return np.array([leg_length, kappa / (mass * leg_length), damping / (mass * leg_length), delta_bar,
                     math.cos(theta_bar), math.sin(theta_bar), mu_k, mu_s, g, 1.0 if use_abs else 0.0,
                     math.sin(theta0), theta_bar, 1.0 / leg_length])
