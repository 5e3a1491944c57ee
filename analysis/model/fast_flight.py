"""The flight phase of the unilateral law in closed form (fast engine), from lift-off to touchdown.

With the tip off the ground no force acts on the massless leg, so the joint torque is zero:
kappa (theta - theta0) + zeta theta' = 0, i.e. theta - theta0 = delta_l exp(-kappa t / zeta) (zeta > 0) or
theta = theta0 held (zeta = 0; lift-off happens at tau = 0, so theta is continuous). The mass flies freely in
the surface frame: x'' = 0, y'' = -G(t). Both integrate exactly; touchdown is the first root of the tip height
y - R sin(theta), located on the closed form. See docs/model.md ("Unilateral contact").
"""

from __future__ import annotations

import math

from labrig.analysis._jit import jit
from labrig.analysis.model.fast_laws import (
    _AW2,
    _CB,
    _DB,
    _G,
    _KM,
    _OM,
    _PH,
    _R,
    _S0,
    _SB,
    _TB,
    _ZM,
    BACKWARD,
    FORWARD,
    decide,
    gravity,
    trig,
)

_FAST = {"contract", "arcp", "nsz"}
_A_XW, _A_NMIN, _A_LIFT, _A_NEG, _A_EVENTS, _A_FIRST, _A_FLIGHT = range(7)


@jit(fastmath=_FAST, error_model="numpy")
def _sin_minus_x(u):
    """sin(u) - u without cancellation."""
    if abs(u) < 0.1:
        u2 = u * u
        return -u * u2 * (1.0 / 6.0 - u2 * (1.0 / 120.0 - u2 * (1.0 / 5040.0 - u2 / 362880.0)))
    return math.sin(u) - u


@jit(fastmath=_FAST, error_model="numpy")
def _fly(tl, tau, yd, C):
    """(y - y_l, y') after flying tau seconds from lift-off at tl with vertical speed yd: y'' = -G(t)."""
    om = C[_OM]
    a = om * tl + C[_PH]
    u = om * tau
    half = math.sin(0.5 * u)
    # cos(a+u) - cos(a) + u sin(a), written without cancellation for small u
    bracket = -2.0 * math.cos(a) * half * half - math.sin(a) * _sin_minus_x(u)
    dy = yd * tau - 0.5 * C[_G] * tau * tau + C[_AW2] / (om * om) * bracket
    vy = yd - C[_G] * tau - C[_AW2] / om * 2.0 * math.cos(a + 0.5 * u) * half
    return dy, vy


@jit(fastmath=_FAST, error_model="numpy")
def _leg(phi_l, tau, C):
    """phi = theta - theta_bar and phi' of the unloaded leg tau seconds after lift-off at phi_l."""
    if C[_ZM] <= 0.0:
        return phi_l, 0.0
    rate = C[_KM] / C[_ZM]
    decay = math.exp(-rate * tau)
    delta = (phi_l + C[_DB]) * decay
    return delta - C[_DB], -rate * delta


@jit(fastmath=_FAST, error_model="numpy")
def _height(phi_l, tl, tau, yd, C):
    """Tip height above the ground tau seconds into the flight."""
    dy, _vy = _fly(tl, tau, yd, C)
    phi, _w = _leg(phi_l, tau, C)
    dphi = phi - phi_l
    ds = 2.0 * math.cos(C[_TB] + phi_l + 0.5 * dphi) * math.sin(0.5 * dphi) if dphi != 0.0 else 0.0
    return dy - C[_R] * ds



@jit(fastmath=_FAST, error_model="numpy")
def _touchdown(phi_l, tl, yd, step, t_stop, C):
    """Seconds from lift-off to touchdown (or to t_stop if the tip is still up then)."""
    height0 = yd  # h(tau) / tau at tau -> 0
    if C[_ZM] > 0.0:
        height0 = yd - C[_R] * math.cos(C[_TB] + phi_l) * _leg(phi_l, 0.0, C)[1]
    lo, hi = 0.0, step
    f_lo = height0
    limit = t_stop - tl
    while True:
        if hi >= limit:
            hi = limit
        f_hi = _height(phi_l, tl, hi, yd, C) / hi
        if f_hi <= 0.0:
            break
        if hi >= limit:
            return limit
        lo, f_lo = hi, f_hi
        hi += step
    if f_lo <= 0.0:
        return 0.0  # no flight: the tip cannot leave (the law's event repeats, or the run chatters)
    for _ in range(80):  # bisection on h / tau: robust and the closed form is cheap
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _height(phi_l, tl, mid, yd, C) / mid > 0.0:
            lo = mid
        else:
            hi = mid
    return hi


@jit(fastmath=_FAST, error_model="numpy")
def _tip_state(xl_l, phi_l, c_l, xd, tau, phi, w, vy, C):
    """Tip-coordinate state (x_l, phi, x_l', phi') of the flying robot; phi' is the leg's (not y'/R cos)."""
    c, s = trig(phi, C[_CB], C[_SB])
    dphi = phi - phi_l
    dc = -2.0 * math.sin(C[_TB] + phi_l + 0.5 * dphi) * math.sin(0.5 * dphi)  # cos(theta) - cos(theta_l)
    xl = xl_l + xd * tau - C[_R] * dc
    return (xl, phi, xd + C[_R] * s * w, w), c, s, vy


@jit(fastmath=_FAST, error_model="numpy")
def flight(t, q, duration, step, period, t_window, acc, x_periods, C):
    """Fly from lift-off at (t, q) to touchdown or `duration`; returns (t, q, regime, sig, tip from rest).

    Records x at the period boundaries and the window start crossed in flight, the flight time and the
    lift; at touchdown the mass keeps its velocity (no impulse) and the leg takes theta' = y' / (R cos theta).
    """
    R = C[_R]
    c_l, s_l = trig(q[1], C[_CB], C[_SB])
    xd = q[2] - R * s_l * q[3]  # body velocity at lift-off (the mass's velocity is continuous)
    yd = R * c_l * q[3]
    xb_l = q[0] + R * c_l
    tau_end = _touchdown(q[1], t, yd, step, duration, C)
    k = int(math.floor(t / period)) + 1
    while k < x_periods.size and k * period <= t + tau_end:
        x_periods[k] = xb_l + xd * (k * period - t)
        k += 1
    if t < t_window <= t + tau_end:
        acc[_A_XW] = xb_l + xd * (t_window - t)
    n_samples = int(tau_end / step) + 1
    for i in range(n_samples + 1):
        dy, _vy = _fly(t, tau_end * i / n_samples, yd, C)
        acc[_A_LIFT] = max(acc[_A_LIFT], R * (s_l - C[_S0]) + dy)
    acc[_A_FLIGHT] += tau_end
    acc[_A_NMIN] = min(acc[_A_NMIN], 0.0)
    _dy, vy = _fly(t, tau_end, yd, C)
    phi, w_leg = _leg(q[1], tau_end, C)
    t_new = t + tau_end
    if t_new >= duration:
        state, _c, _s, _v = _tip_state(q[0], q[1], c_l, xd, tau_end, phi, w_leg, vy, C)
        return duration, state, 2, 1.0, False
    acc[_A_EVENTS] += 1
    c, s = trig(phi, C[_CB], C[_SB])
    w = vy / (R * c)  # touchdown: the tip stays on the ground, so the leg turns with the mass
    state, _c, _s, _v = _tip_state(q[0], q[1], c_l, xd, tau_end, phi, w, vy, C)
    if state[2] > 0.0:
        return t_new, state, FORWARD, 1.0, False
    if state[2] < 0.0:
        return t_new, state, BACKWARD, 1.0, False
    return t_new, state, decide(gravity(t_new, C), phi, w, 2, C), 1.0, True
