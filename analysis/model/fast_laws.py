"""Contact laws of the fast engine: what each regime integrates, which events it watches, what an event does.

The integrator in `fast.py` only steps `rhs(r, ...)`, evaluates `event_values(r, ...)` and calls
`after_event(kind, ...)`; it never asks what a regime means. The structure of every law (events watched per
regime, what each event does) is `laws.LAWS`; these kernels branch on its integer codes and must agree with
it (`watched`, `after_event`; tests/test_model_laws.py checks every law x regime). The numerics here are the
fast engine's own; the reference's are in `contact.ContactModel`. State q = (x_l, phi, x_l', phi') with
phi = theta - theta_bar, in every regime.
"""

from __future__ import annotations

import math

from labrig.analysis._jit import jit
from labrig.analysis.model.laws import ABS, LAWS, NO_EVENT, SIGNED, UNILATERAL, EventKind
from labrig.analysis.model.regimes import Regime

_FAST = {"contract", "arcp", "nsz"}
# The small kernels on the integrator's hot path are inlined where numba compiles their callers ("always"):
# left to LLVM, they stay calls that pass the 17 constants of C by value at every stage (about 1.3x the time).

# Regimes, event kinds and law codes as plain ints for the kernels (values from `Regime` and `laws`).
STICK, FORWARD, BACKWARD, FLIGHT = (int(r) for r in (Regime.STICK, Regime.FORWARD, Regime.BACKWARD, Regime.FLIGHT))
# stick -> slip backward / forward, the sliding tip stops, N reaches 0 in slip, N reaches 0 in stick
EV_SLIP_BACKWARD, EV_SLIP_FORWARD, EV_TIP_STOPS, EV_NORMAL_ZERO, EV_STICK_LIFTS = (
    int(k) for k in (EventKind.SLIP_BACKWARD, EventKind.SLIP_FORWARD, EventKind.TIP_STOPS, EventKind.NORMAL_ZERO,
                     EventKind.STICK_LIFTS))
EV_NONE = NO_EVENT
# the paper's signed N (bilateral), |N| in the friction laws, unilateral (the tip may lift off)
LAW_SIGNED, LAW_ABS, LAW_UNILATERAL = SIGNED.code, ABS.code, UNILATERAL.code
LAW_CODES = {name: spec.code for name, spec in LAWS.items()}

# Indices into the constants tuple C built by `fast.run_constants`.
_R, _KM, _ZM, _DB, _CB, _SB, _MUK, _MUS, _TOL, _G, _AW2, _OM, _PH, _LAW, _S0, _TB, _IR = range(17)


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def trig(phi, cb, sb):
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


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def gravity(t, C):
    """G(t) = g + eta''(t)."""
    return C[_G] + C[_AW2] * math.cos(C[_OM] * t + C[_PH])


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def torque_rm(phi, w, C):
    """Joint torque / (m R)."""
    return C[_KM] * (phi + C[_DB]) + C[_ZM] * w


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def body_x(q, C):
    """Joint x (m) of state q."""
    return q[0] + C[_R] * trig(q[1], C[_CB], C[_SB])[0]


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def rhs(r, sig, G, q, C):
    """Time derivative of q in contact regime r; sig is sign(N) for the "abs" law (1 otherwise)."""
    vl, phi, w = q[2], q[1], q[3]
    c, s = trig(phi, C[_CB], C[_SB])
    torque = torque_rm(phi, w, C)
    if r == STICK:
        return 0.0, w, 0.0, -(G * c + torque) * C[_IR]
    mu = C[_MUK] * r * sig
    denominator = c + mu * s
    inv = 1.0 / (c * denominator)
    normal = -torque * c * inv  # N / m
    inv_c = denominator * inv
    rw2 = C[_R] * w * w
    f_stick = c * (G * s - rw2) + s * torque  # friction that would hold the tip, / m
    return vl, w, (-mu * normal - f_stick) * inv_c * inv_c, (normal - G + s * rw2) * inv_c * C[_IR]


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def stick_margins(c, s, torque, load, C):
    """Stick -> slip event functions (backward, forward) and the stick normal force / m.

    Slip in a direction starts when its margin reaches zero: the static limit is exceeded and the slip
    equations would move the tip that way (the second term; it only matters for N < 0 or mu_s < mu_k).
    """
    f = c * load + s * torque
    normal = s * load - c * torque
    if C[_LAW] == LAW_ABS:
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


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def margins(G, phi, w, C):
    """`stick_margins` at a state."""
    c, s = trig(phi, C[_CB], C[_SB])
    return stick_margins(c, s, torque_rm(phi, w, C), G * s - C[_R] * w * w, C)


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def watched(r, C):
    """The (up to three) event kinds contact regime r watches under the law in C, as `laws.LAWS` lists them;
    EV_NONE fills unused slots. Flight watches none (`fast_flight` integrates it to touchdown)."""
    law = C[_LAW]
    if r == STICK:
        return EV_SLIP_BACKWARD, EV_SLIP_FORWARD, EV_STICK_LIFTS if law == LAW_UNILATERAL else EV_NONE
    return EV_TIP_STOPS, EV_NORMAL_ZERO if law != LAW_SIGNED else EV_NONE, EV_NONE


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def rhs_ext(r, sig, G, q, C):
    """rhs at a step's end plus what the step check needs, sharing one trig evaluation.

    Returns (derivative, N / m, sin theta, the three event values of `watched(r)`, slip denominator);
    an event fires when its value is <= 0.
    """
    vl, phi, w = q[2], q[1], q[3]
    c, s = trig(phi, C[_CB], C[_SB])
    torque = torque_rm(phi, w, C)
    rw2 = C[_R] * w * w
    load = G * s - rw2
    if r == STICK:
        backward, forward, normal = stick_margins(c, s, torque, load, C)
        return (0.0, w, 0.0, -(G * c + torque) * C[_IR]), normal, s, backward, forward, normal, 1.0
    mu = C[_MUK] * r * sig
    denominator = c + mu * s
    inv = 1.0 / (c * denominator)
    normal = -torque * c * inv
    inv_c = denominator * inv
    f_stick = c * load + s * torque
    k = (vl, w, (-mu * normal - f_stick) * inv_c * inv_c, (normal - G + s * rw2) * inv_c * C[_IR])
    return k, normal, s, r * vl, -sig * torque, 1.0, denominator


@jit(fastmath=_FAST, inline="always", error_model="numpy")
def event_of(kind, G, vl, phi, w, r, sig, C):
    """Event function `kind` at (x_l', phi, phi') and G; positive means "no switch yet"."""
    if kind == EV_TIP_STOPS:
        return r * vl
    if kind == EV_NORMAL_ZERO:
        return -sig * torque_rm(phi, w, C)
    backward, forward, normal = margins(G, phi, w, C)
    if kind == EV_SLIP_BACKWARD:
        return backward
    if kind == EV_SLIP_FORWARD:
        return forward
    return normal


@jit(fastmath=_FAST, error_model="numpy")
def decide(G, phi, w, ended, C):
    """Regime from rest (tip velocity zero) at this state; `ended` is the slip that just stopped."""
    backward, forward, _normal = margins(G, phi, w, C)
    if backward > 0.0 and forward > 0.0:
        return STICK
    choice = BACKWARD if backward <= forward else FORWARD
    return STICK if choice == ended else choice


@jit(fastmath=_FAST, error_model="numpy")
def slip_sign(phi, w, C):
    """sign(N) at the start of a slip: N has the sign of -tau under "abs"; 1 for the other laws."""
    if C[_LAW] != LAW_ABS:
        return 1.0
    return -1.0 if torque_rm(phi, w, C) > 0.0 else 1.0


@jit(fastmath=_FAST, error_model="numpy")
def after_event(kind, r, sig, G, qe, C):
    """(new regime, sig, state, tip starts from rest) once event `kind` fired in regime r at state qe: the
    `laws.Effect` of that kind under the law in C (flip sigma, lift off, slip, decide from rest)."""
    if kind == EV_NORMAL_ZERO and C[_LAW] == LAW_ABS:  # same slip, other friction branch
        return r, -sig, qe, False
    if kind == EV_NORMAL_ZERO or kind == EV_STICK_LIFTS:
        return FLIGHT, 1.0, qe, False
    if kind == EV_TIP_STOPS:
        new = decide(G, qe[1], qe[3], r, C)
    else:
        new = BACKWARD if kind == EV_SLIP_BACKWARD else FORWARD
    q = (qe[0], qe[1], 0.0, qe[3])
    return new, slip_sign(q[1], q[3], C) if new != STICK else sig, q, new != STICK
