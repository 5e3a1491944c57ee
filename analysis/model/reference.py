"""Accurate event-driven integration of the dry-friction model with scipy (DOP853, located switching events).

Coordinates follow the paper: stick integrates (theta - theta0, theta'), slip integrates the joint's deviations
(x - R cos theta0, y - R sin theta0, x', y'), so 1e-9 m motions keep full precision. Slow (~0.5 s per
experimental frequency) but the yardstick for the fast engine. The run follows the law's structure in
`laws.LAWS` (events watched per regime, what each does); its forces are its own (`contact.ContactModel`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model.contact import ContactModel
from labrig.analysis.model.drive import Drive
from labrig.analysis.model.equilibrium import equilibrium_deflection
from labrig.analysis.model.laws import Effect, EventKind, Transition
from labrig.analysis.model.params import RobotParams
from labrig.analysis.model.reference_flight import Flight
from labrig.analysis.model.regimes import Regime
from labrig.analysis.model.resonances import resonances
from labrig.analysis.model.result import Diagnostics, SimulationResult, SwitchEvent

#: Relative tolerance of the reference; 1e-10 is ~1 % off at some experimental frequencies (research notes).
REFERENCE_RTOL = 1e-12
_MAX_SEGMENTS_PER_CYCLE = 400


@dataclass
class _Segment:
    """One stretch of constant regime with its dense solution."""

    t0: float
    t1: float
    regime: Regime
    sigma: float
    tip: float  # tip position during stick (unused in slip)
    sol: Any  # scipy OdeSolution (contact), Flight (flight), or None for a zero-length segment
    state0: np.ndarray

    def states(self, t: np.ndarray) -> np.ndarray:
        if self.sol is None or t.size == 0:
            return np.repeat(self.state0[:, None], t.size, axis=1)
        return self.sol(t)


#: The reference's own validity event, watched in every contact regime after the law's events: the leg angle
#: reaches 0 or 90 deg (in slip also the friction denominator cos theta - mu_k sin theta reaches 0).
_BREAKDOWN = "breakdown"


def _armed(watched: tuple[EventKind, ...], functions: dict[EventKind, Callable[[float, np.ndarray], float]],
           breakdown: Callable[[float, np.ndarray], float]) -> tuple[list, list]:
    """(kinds, terminal event functions) for solve_ivp: the watched kinds' functions, then the breakdown."""
    events = [functions[kind] for kind in watched] + [breakdown]
    for event in events:
        event.terminal = True  # type: ignore[attr-defined]  # solve_ivp reads event options from the function's attributes
    return [*watched, _BREAKDOWN], events


@dataclass
class _Walk:
    """A run between segments: time, regime, sigma, stick tip and both coordinate sets, and what was recorded."""

    t: float
    regime: Regime
    sigma: float
    tip: float
    stick_state: np.ndarray
    slip_state: np.ndarray | None
    segments: list[_Segment] = field(default_factory=list)
    events: list[SwitchEvent] = field(default_factory=list)

    def slip(self) -> np.ndarray:
        """The slip coordinates, which every slip and flight segment starts from."""
        if self.slip_state is None:
            raise AnalysisError(f"internal: no slip coordinates at t = {self.t:.6g} s in regime {self.regime.name}")
        return self.slip_state

    def switch(self, new: Regime) -> None:
        """Record the change to regime `new` at the current time and take it."""
        self.events.append(SwitchEvent(self.t, self.regime, new))
        self.regime = new


class _Geometry:
    """Maps between the stick and slip coordinates (all as deviations from the unloaded leg)."""

    def __init__(self, p: RobotParams) -> None:
        self.r = p.leg_length
        self.c0 = math.cos(p.theta0)
        self.s0 = math.sin(p.theta0)

    def offsets(self, delta: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(R cos theta - R cos theta0, R sin theta - R sin theta0) computed without cancellation."""
        half = np.sin(np.asarray(delta) / 2.0)
        cos_m1 = -2.0 * half * half
        sin_d = np.sin(delta)
        return self.r * (self.c0 * cos_m1 - self.s0 * sin_d), self.r * (self.s0 * cos_m1 + self.c0 * sin_d)

    def delta_from_dy(self, dy: np.ndarray) -> np.ndarray:
        """theta - theta0 from y - R sin theta0 (Newton on the exact relation; asin loses the small part)."""
        return np.array([self.delta_of(float(v)) for v in np.atleast_1d(dy)]).reshape(np.shape(dy))

    def delta_of(self, dy: float) -> float:
        """Scalar `delta_from_dy`, the hot path of the slip right-hand side."""
        target = dy / self.r
        c0, s0 = self.c0, self.s0
        delta = target / c0
        for _ in range(12):
            half = math.sin(0.5 * delta)
            sin_d = math.sin(delta)
            residual = c0 * sin_d - 2.0 * s0 * half * half - target
            slope = c0 * math.cos(delta) - s0 * sin_d  # cos(theta0 + delta)
            if slope <= 0.0:
                return math.pi / 2 - math.asin(s0)  # past vertical: the breakdown event stops the run
            step = residual / slope
            delta -= step
            if abs(step) <= 1e-17 + 1e-16 * abs(delta):
                break
        return delta


class ModelBreakdown(AnalysisError):
    """The model itself fails at time `t` (leg angle leaves (0, 90) deg, or the slip normal force diverges)."""

    def __init__(self, t: float, reason: str) -> None:
        super().__init__(f"model breakdown at t = {t:.6g} s: {reason} — lower the drive amplitude, add damping "
                         "or shorten the run")
        self.t = t
        self.reason = reason


def _check_theta(theta: float, t: float) -> None:
    if not 0.0 < theta < math.pi / 2:
        raise ModelBreakdown(t, f"leg angle {math.degrees(theta):.2f} deg left (0, 90) deg (undamped slip resonance)")


class ReferenceIntegrator:
    """Event-driven integration of one run; `run()` returns a SimulationResult."""

    def __init__(self, p: RobotParams, drive: Drive, duration: float, normal: str = "signed",
                 rtol: float = REFERENCE_RTOL, sample_dt: float | None = None,
                 initial_deflection: float | None = None) -> None:
        if not duration > 0.0:
            raise AnalysisError(f"duration {duration!r} s is not positive — give a run length above 0")
        self.p = p
        self.drive = drive
        self.duration = float(duration)
        self.normal = normal
        self.contact = ContactModel(p, drive, normal)
        self.geometry = _Geometry(p)
        self.rtol = rtol
        res = resonances(p)
        fastest = max(drive.omega, res.omega_yn_exact if math.isfinite(res.omega_yn_exact) else res.omega_y)
        self.period = 2.0 * math.pi / drive.omega
        self.max_step = min(self.period, 2.0 * math.pi / fastest) / 8.0
        self.sample_dt = sample_dt or min(self.period, 2.0 * math.pi / fastest) / 64.0
        delta_bar = equilibrium_deflection(p)
        angle_scale = abs(delta_bar)
        if drive.amplitude > 0.0:
            angle_scale = min(angle_scale, drive.amplitude / p.leg_length)
        angle_scale = max(angle_scale, 1e-300)
        self.atol_stick = rtol * np.array([angle_scale, angle_scale * fastest])
        length_scale = angle_scale * p.leg_length
        self.atol_slip = rtol * np.array([length_scale, length_scale, length_scale * fastest,
                                          length_scale * fastest])
        self.delta_bar = delta_bar
        self.start_deflection = delta_bar if initial_deflection is None else float(initial_deflection)
        self.max_segments = int(_MAX_SEGMENTS_PER_CYCLE * (self.duration / self.period + 1.0)) + 1000

    # --- right-hand sides and event functions -------------------------------------------------
    def _stick_rhs(self, t: float, u: np.ndarray) -> np.ndarray:
        p = self.p
        delta, theta_dot = u
        theta = p.theta0 + delta
        accel = (-self.contact.gravity(t) * math.cos(theta) / p.leg_length
                 - self.contact.torque(delta, theta_dot) / (p.mass * p.leg_length**2))
        return np.array([theta_dot, accel])

    def _slip_kinematics(self, u: np.ndarray) -> tuple[float, float, float]:
        delta = self.geometry.delta_of(float(u[1]))
        theta = self.p.theta0 + delta
        cos_t = math.cos(theta)
        if cos_t <= 0.0:
            cos_t = 1e-300
        return delta, theta, u[3] / (self.p.leg_length * cos_t)

    def _slip_rhs(self, t: float, u: np.ndarray, direction: int, sigma: float) -> np.ndarray:
        delta, theta, theta_dot = self._slip_kinematics(u)
        _check_theta(theta, t)  # a trial stage past the leg's vertical (y >= R) is the breakdown, not a slip
        f, normal = self.contact.slip_forces(delta, theta_dot, direction, sigma)
        m = self.p.mass
        return np.array([u[2], u[3], f / m, normal / m - self.contact.gravity(t)])

    def _tip_velocity(self, u: np.ndarray) -> float:
        _delta, theta, _ = self._slip_kinematics(u)
        return u[2] + u[3] * math.tan(theta)

    # --- maps ------------------------------------------------------------------------------
    def _to_slip(self, tip: float, u: np.ndarray) -> np.ndarray:
        delta, theta_dot = u
        theta = self.p.theta0 + delta
        dx, dy = self.geometry.offsets(delta)
        r = self.p.leg_length
        return np.array([tip + dx, dy, -r * math.sin(theta) * theta_dot, r * math.cos(theta) * theta_dot])

    def _to_stick(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        delta, _theta, theta_dot = self._slip_kinematics(u)
        dx, _dy = self.geometry.offsets(delta)
        return float(u[0] - dx), np.array([delta, theta_dot])

    # --- integration ----------------------------------------------------------------------------
    def _solve(self, fun, t0: float, u0: np.ndarray, atol: np.ndarray, events: list, first_step: float):
        return solve_ivp(fun, (t0, self.duration), u0, method="DOP853", rtol=self.rtol, atol=atol,
                         max_step=self.max_step, first_step=first_step, events=events, dense_output=True)

    def _stick_events(self) -> tuple[list, list]:
        """(kinds, event functions) of a stick segment: the law's watched events, then the breakdown."""

        def backward(t, u):
            return self.contact.switch_margins(t, u[0], u[1])[0]

        def forward(t, u):
            return self.contact.switch_margins(t, u[0], u[1])[1]

        def lifts(t, u):
            return self.contact.stick_forces(t, u[0], u[1])[1]

        def breakdown(t, u):
            theta = self.p.theta0 + u[0]
            return min(theta, math.pi / 2 - theta)

        functions = {EventKind.SLIP_BACKWARD: backward, EventKind.SLIP_FORWARD: forward,
                     EventKind.STICK_LIFTS: lifts}
        for event in (*functions.values(), breakdown):
            event.direction = -1  # type: ignore[attr-defined]  # solve_ivp reads event options from the function's attributes
        return _armed(self.contact.spec.watched[Regime.STICK], functions, breakdown)

    def _slip_events(self, direction: int, sigma: float) -> tuple[list, list]:
        """(kinds, event functions) of a slip segment: the law's watched events, then the breakdown."""

        def stops(t, u):
            return self._tip_velocity(u)

        def normal_zero(t, u):
            delta, _theta, theta_dot = self._slip_kinematics(u)
            return -sigma * self.contact.torque(delta, theta_dot)

        def breakdown(t, u):
            y = self.p.leg_length * self.geometry.s0 + u[1]
            theta = math.asin(min(max(y / self.p.leg_length, -1.0), 1.0))
            margin = min(theta, math.pi / 2 - theta)
            if direction * sigma < 0:
                margin = min(margin, math.cos(theta) - self.p.mu_k * math.sin(theta))
            return margin

        stops.direction = -direction  # type: ignore[attr-defined]  # solve_ivp reads event options from the function's attributes
        normal_zero.direction = -1  # type: ignore[attr-defined]  # solve_ivp reads event options from the function's attributes
        breakdown.direction = -1  # type: ignore[attr-defined]  # solve_ivp reads event options from the function's attributes
        functions = {EventKind.TIP_STOPS: stops, EventKind.NORMAL_ZERO: normal_zero}
        return _armed(self.contact.spec.watched[Regime(direction)], functions, breakdown)

    # --- the run: segments of constant regime, each ended by an event the law names --------------------
    def run(self) -> SimulationResult:
        """Integrate from rest (tip at x_l = 0, leg at `start_deflection`) to `duration`."""
        walk = self._start()
        while walk.t < self.duration:
            if len(walk.segments) > self.max_segments:
                raise AnalysisError(
                    f"more than {self.max_segments} stick/slip switches by t = {walk.t:.6g} s (chattering)"
                    " — check mu_s >= mu_k and the drive amplitude"
                )
            if walk.regime == Regime.FLIGHT:
                self._flight(walk)
            elif walk.regime != Regime.STICK and self._fires_at_slip_start(walk):
                continue  # e.g. lifted off as the slip began: fly next
            elif not self._segment(walk):
                break  # the segment reached the run's end
        return self._result(walk.segments, walk.events)

    def _start(self) -> _Walk:
        """At rest at `start_deflection`, tip at 0, in the regime the margins decide."""
        stick_state = np.array([self.start_deflection, 0.0])
        regime = self.contact.decide(0.0, *stick_state)
        slip_state = self._to_slip(0.0, stick_state) if regime != Regime.STICK else None
        return _Walk(0.0, regime, self.contact.slip_sigma(*stick_state), 0.0, stick_state, slip_state)

    def _segment(self, walk: _Walk) -> bool:
        """Integrate the current contact regime to its first event and apply it; False once the run ends."""
        micro = 1e-7 * self.period
        if walk.regime == Regime.STICK:
            kinds, events = self._stick_events()
            sol = self._solve(self._stick_rhs, walk.t, walk.stick_state, self.atol_stick, events, micro)
        else:
            direction, sigma = int(walk.regime), walk.sigma
            kinds, events = self._slip_events(direction, sigma)

            def rhs(tt: float, uu: np.ndarray) -> np.ndarray:
                return self._slip_rhs(tt, uu, direction, sigma)

            sol = self._solve(rhs, walk.t, walk.slip(), self.atol_slip, events, micro)
        if sol.status < 0:
            raise AnalysisError(f"the reference integrator failed at t = {walk.t:.6g} s ({sol.message})"
                                " — shorten the run or report this parameter set")
        t_end = float(sol.t[-1])
        u_end = sol.y[:, -1].copy()
        walk.segments.append(_Segment(walk.t, t_end, walk.regime, walk.sigma, walk.tip, sol.sol, sol.y[:, 0].copy()))
        if sol.status == 0:
            return False
        fired = [kind for kind, times in zip(kinds, sol.t_events) if len(times)]
        walk.t = t_end
        self._after(walk, fired[0], u_end)
        return True

    def _after(self, walk: _Walk, kind: EventKind | str, u_end: np.ndarray) -> None:
        """Handle the event `kind` that ended a contact segment in state u_end (its regime's coordinates)."""
        if walk.regime == Regime.STICK:
            walk.stick_state = u_end
            _check_theta(self.p.theta0 + u_end[0], walk.t)
            if kind is _BREAKDOWN:  # grazed the angle bound without leaving it: stick on
                return
        else:
            _delta, theta, _theta_dot = self._slip_kinematics(u_end)
            _check_theta(theta, walk.t)
            if kind is _BREAKDOWN:
                raise ModelBreakdown(walk.t, "the slip normal force diverges")
        if not isinstance(kind, EventKind):
            raise AnalysisError(f"internal: unknown event {kind!r} at t = {walk.t:.6g} s")
        self._apply(walk, self.contact.spec.transitions[kind], u_end)

    def _apply(self, walk: _Walk, transition: Transition, u_end: np.ndarray) -> None:
        """The law's transition at the current time; u_end is the state in the current regime's coordinates."""
        if transition.effect is Effect.FLIP_SIGMA:
            walk.sigma = -walk.sigma
            walk.slip_state = u_end
            return
        if transition.effect is Effect.LIFT_OFF:
            walk.slip_state = self._to_slip(walk.tip, u_end) if walk.regime == Regime.STICK else u_end
            walk.switch(Regime.FLIGHT)
            return
        if transition.effect is Effect.SLIP:
            if transition.to is None:
                raise AnalysisError("internal: a SLIP transition without a direction")
            new = transition.to
        else:  # Effect.DECIDE: the sliding tip stopped
            walk.tip, walk.stick_state = self._to_stick(u_end)
            delta, theta_dot = walk.stick_state
            new = self.contact.decide(walk.t, delta, theta_dot, ended=walk.regime)
        if new != Regime.STICK:
            walk.sigma = self.contact.slip_sigma(*walk.stick_state)
            walk.slip_state = self._to_slip(walk.tip, walk.stick_state)
        walk.switch(new)

    def _fires_at_slip_start(self, walk: _Walk) -> bool:
        """Apply an event the law checks as a slip begins if it is already past zero (see `LawSpec`); the
        reference has that test for NORMAL_ZERO (`_pulls`), another kind would need its own here."""
        past_zero = {EventKind.NORMAL_ZERO: self._pulls}
        for kind in self.contact.spec.checked_at_slip_start:
            if past_zero[kind](walk.slip()):
                self._apply(walk, self.contact.spec.transitions[kind], walk.slip())
                return True
        return False

    # --- flight (a law that lifts off) -----------------------------------------------------------------
    def _flight(self, walk: _Walk) -> None:
        """Fly from lift-off to touchdown (or the run's end) in closed form; touchdown picks the regime."""
        flight, t_end = self._fly(walk.t, walk.slip())
        walk.segments.append(_Segment(walk.t, t_end, Regime.FLIGHT, 1.0, 0.0, flight, walk.slip().copy()))
        walk.t = min(t_end, self.duration)
        if t_end >= self.duration:
            return
        walk.slip_state, new, walk.stick_state, walk.tip = self._touchdown(flight, t_end)
        walk.switch(new)

    def _pulls(self, u: np.ndarray) -> bool:
        """Whether the slip at body deviations u needs a pulling ground (N < 0, i.e. tau > 0): the event
        NORMAL_ZERO already past zero as a slip starts (a law that checks it has sigma = 1)."""
        delta, _theta, theta_dot = self._slip_kinematics(u)
        return self.contact.torque(delta, theta_dot) / self.p.leg_length > self.contact.tol_force

    def _fly(self, t: float, u: np.ndarray) -> tuple[Flight, float]:
        """The flight from lift-off at t with body deviations u, and its touchdown time (or the run's end)."""
        delta = self.geometry.delta_of(float(u[1]))
        flight = Flight(self.p, self.contact.drive_accel, self.drive.omega, self.drive.phase, t, u, delta)
        # scan finely: a brief touch between two scan points would be missed (the tip grazes the ground)
        return flight, flight.touchdown(self.max_step / 32.0, self.duration)

    def _touchdown(self, flight: Flight, t: float) -> tuple[np.ndarray, Regime, np.ndarray, float]:
        """(slip state, regime, stick state, tip) at touchdown: the mass keeps its velocity (no impulse)."""
        dx, dy, xd, yd = (float(v) for v in flight.body(t))
        u = np.array([dx, dy, xd, yd])
        tip_velocity = self._tip_velocity(u)
        tip, stick_state = self._to_stick(u)
        if tip_velocity > 0.0:
            return u, Regime.FORWARD, stick_state, tip
        if tip_velocity < 0.0:
            return u, Regime.BACKWARD, stick_state, tip
        new = self.contact.decide(t, *stick_state)
        return self._to_slip(tip, stick_state), new, stick_state, tip

    # --- sampling -----------------------------------------------------------------------------
    def _segment_of(self, segments: list[_Segment], t: np.ndarray) -> np.ndarray:
        starts = np.array([s.t0 for s in segments])
        return np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1)

    def _kinematics(self, seg: _Segment, tt: np.ndarray) -> tuple[Any, ...]:
        """(body dx, dy, x', y', theta - theta0, theta', tip x, tip x') of one segment at times tt."""
        p = self.p
        if seg.regime == Regime.FLIGHT:
            body, dy, x_dot, y_dot = seg.sol.body(tt)
            delta = seg.sol.delta(tt)
            theta_dot = seg.sol.delta_dot(tt)
            tip = body - self.geometry.offsets(delta)[0]
            tip_dot = x_dot + p.leg_length * np.sin(p.theta0 + delta) * theta_dot
            return body, dy, x_dot, y_dot, delta, theta_dot, tip, tip_dot
        u = seg.states(tt)
        if seg.regime == Regime.STICK:
            delta, theta_dot = u
            dx, dy = self.geometry.offsets(delta)
            tip = np.full(tt.size, seg.tip)
            theta = p.theta0 + delta
            return (tip + dx, dy, -p.leg_length * np.sin(theta) * theta_dot, p.leg_length * np.cos(theta) * theta_dot,
                    delta, theta_dot, tip, np.zeros(tt.size))
        body, dy, x_dot, y_dot = u
        delta = np.asarray(self.geometry.delta_from_dy(dy))
        theta = p.theta0 + delta
        tip = body - self.geometry.offsets(delta)[0]
        return (body, dy, x_dot, y_dot, delta, y_dot / (p.leg_length * np.cos(theta)), tip,
                x_dot + y_dot * np.tan(theta))

    def _evaluate(self, segments: list[_Segment], t: np.ndarray, forces: bool = True) -> dict[str, np.ndarray]:
        """Physical quantities at times `t` (any order) from the segments' dense output."""
        p = self.p
        names = ("x", "y", "theta", "x_l", "x_dot", "y_dot", "theta_dot", "x_l_dot", "normal_force",
                 "friction_force")
        out: dict[str, np.ndarray] = {name: np.zeros(t.size) for name in names}
        regime = np.empty(t.size, dtype=np.int8)
        which = self._segment_of(segments, t)
        for k in np.unique(which):
            seg = segments[k]
            mask = which == k
            tt = t[mask]
            body, dy, x_dot, y_dot, delta, theta_dot, tip, tip_dot = self._kinematics(seg, tt)
            out["theta"][mask] = p.theta0 + delta
            out["x_l"][mask] = tip
            out["x"][mask] = body + p.leg_length * self.geometry.c0
            out["y"][mask] = dy + p.leg_length * self.geometry.s0
            out["x_dot"][mask] = x_dot
            out["y_dot"][mask] = y_dot
            out["theta_dot"][mask] = theta_dot
            out["x_l_dot"][mask] = tip_dot
            regime[mask] = int(seg.regime)
            if not forces:
                continue
            if seg.regime == Regime.FLIGHT:
                pairs = [(0.0, 0.0)] * tt.size
            elif seg.regime == Regime.STICK:
                pairs = [self.contact.stick_forces(ti, di, wi) for ti, di, wi in zip(tt, delta, theta_dot)]
            else:
                pairs = [self.contact.slip_forces(di, wi, int(seg.regime), seg.sigma)
                         for di, wi in zip(delta, theta_dot)]
            pairs_arr = np.array(pairs, dtype=float).reshape(-1, 2)
            out["friction_force"][mask] = pairs_arr[:, 0]
            out["normal_force"][mask] = pairs_arr[:, 1]
        out["regime"] = regime
        return out

    def _result(self, segments: list[_Segment], events: list[SwitchEvent]) -> SimulationResult:
        grid = np.arange(0.0, self.duration, self.sample_dt)
        starts = np.array([s.t0 for s in segments])
        t = np.unique(np.concatenate([grid, starts, [self.duration]]))
        sampled = self._evaluate(segments, t)
        normal = sampled["normal_force"]
        weights = np.diff(t)
        # under a law that lifts off N is >= 0 up to the event location's rounding (~1e-9 of the largest load)
        floor = -self.contact.tol_force if self.contact.spec.lifts_off else 0.0
        negative = 0.5 * ((normal[:-1] < floor).astype(float) + (normal[1:] < floor).astype(float))
        diagnostics = Diagnostics(
            normal_force_min=float(normal.min()),
            max_lift=float(np.max(sampled["y"] - self.p.leg_length * self.geometry.s0)),
            negative_normal_fraction=float(np.sum(weights * negative) / self.duration),
        )

        def body_x(times: np.ndarray) -> np.ndarray:
            return self._evaluate(segments, times, forces=False)["x"]

        def tip_x(times: np.ndarray) -> np.ndarray:
            return self._evaluate(segments, times, forces=False)["x_l"]

        return SimulationResult(
            params=self.p, drive=self.drive, normal=self.normal, duration=self.duration,
            t=t, x=sampled["x"], y=sampled["y"], theta=sampled["theta"], x_l=sampled["x_l"],
            x_dot=sampled["x_dot"], y_dot=sampled["y_dot"], theta_dot=sampled["theta_dot"],
            x_l_dot=sampled["x_l_dot"],
            regime=sampled["regime"], normal_force=normal, friction_force=sampled["friction_force"],
            events=tuple(events), diagnostics=diagnostics, _body_x=body_x, _tip_x=tip_x,
        )
