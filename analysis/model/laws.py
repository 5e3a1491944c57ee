"""The contact laws' structure, shared by both model engines: which events each regime watches, what each does.

A law is one frozen `LawSpec` in `LAWS`: per regime the event kinds it watches, per event kind its
`Transition`. Only this structure is shared. Each engine keeps its own numerics, so the reference stays an
independent check on the fast engine: the reference computes forces and event functions in `contact.py` /
`reference.py` (scipy), the fast engine in `fast_laws.py` (numba kernels, which branch on the integer values
of `EventKind`, `Regime` and `LawSpec.code`; tests/test_model_laws.py checks them against these specs).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from types import MappingProxyType
from typing import Protocol, runtime_checkable

from labrig.analysis.model.regimes import Regime


class EventKind(IntEnum):
    """A switching event of the contact; the values are the fast kernels' integer event codes."""

    SLIP_BACKWARD = 0  # stick: the backward slip margin reaches 0
    SLIP_FORWARD = 1  # stick: the forward slip margin reaches 0
    TIP_STOPS = 2  # slip: the tip velocity reaches 0
    NORMAL_ZERO = 3  # slip: the normal force N reaches 0
    STICK_LIFTS = 4  # stick: N reaches 0


#: The fast kernels' code for an unused event slot.
NO_EVENT = -1

SLIPS = (Regime.FORWARD, Regime.BACKWARD)


class Effect(Enum):
    """What an event does to the run."""

    SLIP = "slip"  # stick -> slide in `Transition.to`, tip starting from rest
    DECIDE = "decide"  # the sliding tip stopped: stick, or the other slip, chosen from rest
    FLIP_SIGMA = "flip_sigma"  # the same slip, N changed sign: the other branch of the |N| friction law
    LIFT_OFF = "lift_off"  # the tip leaves the ground: flight (in closed form) until touchdown


#: The regimes an event of each effect may be watched from.
_FROM: dict[Effect, tuple[Regime, ...]] = {Effect.SLIP: (Regime.STICK,), Effect.DECIDE: SLIPS,
                                           Effect.FLIP_SIGMA: SLIPS,
                                           Effect.LIFT_OFF: (Regime.STICK, *SLIPS)}


@dataclass(frozen=True)
class Transition:
    """The effect of one event kind; `to` is the slip direction of `Effect.SLIP` (None otherwise)."""

    effect: Effect
    to: Regime | None = None


@dataclass(frozen=True, eq=False)  # eq=False: hashed by identity (its mappings are not hashable)
class LawSpec:
    """One contact law's structure: watched events per regime, the transition of each event kind.

    `abs_friction`: the friction laws use |N|, so a slip carries sigma = sign(N) (else sigma = 1).
    `checked_at_slip_start`: events a slip tests as it begins; one already past zero fires at once (the
    unilateral law: a slip that would need a pulling ground, N < 0, lifts off before it moves).
    """

    name: str
    code: int
    watched: Mapping[Regime, tuple[EventKind, ...]]
    transitions: Mapping[EventKind, Transition]
    abs_friction: bool = False
    checked_at_slip_start: tuple[EventKind, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "watched", MappingProxyType(dict(self.watched)))
        object.__setattr__(self, "transitions", MappingProxyType(dict(self.transitions)))
        _validate(self)

    @property
    def regimes(self) -> tuple[Regime, ...]:
        """The regimes this law can be in (FLIGHT only for a law that lifts off)."""
        return tuple(self.watched)

    @property
    def lifts_off(self) -> bool:
        """Whether some event leads to flight (then N >= 0 throughout, up to event location)."""
        return any(t.effect is Effect.LIFT_OFF for t in self.transitions.values())

    def switches(self) -> frozenset[tuple[Regime, Regime]]:
        """Every (before, after) regime change the law allows; a sigma flip stays in its slip (no change)."""
        found = set()
        for regime, kinds in self.watched.items():
            for kind in kinds:
                found |= {(regime, after) for after in _afters(self.transitions[kind], regime)}
        if self.lifts_off:  # touchdown: the tip's velocity, or a decision from rest, picks the regime
            found |= {(Regime.FLIGHT, after) for after in (Regime.STICK, *SLIPS)}
        return frozenset(found)


def _afters(transition: Transition, regime: Regime) -> tuple[Regime, ...]:
    """The regimes `transition` may lead to from `regime`."""
    if transition.effect is Effect.SLIP:
        if transition.to is None:
            raise ValueError("a SLIP transition needs the slip direction it leads to")
        return (transition.to,)
    if transition.effect is Effect.DECIDE:  # stick, or the slip other than the one that ended
        return tuple(r for r in (Regime.STICK, *SLIPS) if r != regime)
    if transition.effect is Effect.LIFT_OFF:
        return (Regime.FLIGHT,)
    return ()


def _validate(spec: LawSpec) -> None:
    """Reject an inconsistent spec at import: every watched event has a transition legal from its regime."""
    for regime, kinds in spec.watched.items():
        for kind in kinds:
            transition = spec.transitions.get(kind)
            if transition is None:
                raise ValueError(f"law {spec.name!r}: {regime.name} watches {kind.name}, which has no transition")
            if regime not in _FROM[transition.effect]:
                raise ValueError(f"law {spec.name!r}: {kind.name} ({transition.effect.value}) cannot fire in "
                                 f"{regime.name}")
            if (transition.effect is Effect.SLIP) != (transition.to in SLIPS):
                raise ValueError(f"law {spec.name!r}: {kind.name} needs a slip direction exactly for 'slip'")
    if spec.lifts_off != (Regime.FLIGHT in spec.watched):
        raise ValueError(f"law {spec.name!r}: a law has the FLIGHT regime exactly when an event lifts off")
    if any(t.effect is Effect.FLIP_SIGMA for t in spec.transitions.values()) and not spec.abs_friction:
        raise ValueError(f"law {spec.name!r}: only an |N| friction law flips sigma")
    if not all(kind in spec.watched[slip] for slip in SLIPS for kind in spec.checked_at_slip_start):
        raise ValueError(f"law {spec.name!r}: a slip can only check at its start an event it watches")


_STICK = (EventKind.SLIP_BACKWARD, EventKind.SLIP_FORWARD)
_BILATERAL = {EventKind.SLIP_BACKWARD: Transition(Effect.SLIP, Regime.BACKWARD),
              EventKind.SLIP_FORWARD: Transition(Effect.SLIP, Regime.FORWARD),
              EventKind.TIP_STOPS: Transition(Effect.DECIDE)}
_LIFT = Transition(Effect.LIFT_OFF)

#: The paper's literal law: N may be negative, the contact is bilateral.
SIGNED = LawSpec("signed", 0, {Regime.STICK: _STICK, Regime.FORWARD: (EventKind.TIP_STOPS,),
                               Regime.BACKWARD: (EventKind.TIP_STOPS,)}, _BILATERAL)
#: |N| in both friction laws: when N changes sign in slip the friction changes branch.
ABS = LawSpec("abs", 1, {Regime.STICK: _STICK, Regime.FORWARD: (EventKind.TIP_STOPS, EventKind.NORMAL_ZERO),
                         Regime.BACKWARD: (EventKind.TIP_STOPS, EventKind.NORMAL_ZERO)},
              {**_BILATERAL, EventKind.NORMAL_ZERO: Transition(Effect.FLIP_SIGMA)}, abs_friction=True)
#: The ground only pushes: N reaching 0 lifts the tip off (in stick or slip); flight ends at touchdown.
UNILATERAL = LawSpec("unilateral", 2,
                     {Regime.STICK: (*_STICK, EventKind.STICK_LIFTS),
                      Regime.FORWARD: (EventKind.TIP_STOPS, EventKind.NORMAL_ZERO),
                      Regime.BACKWARD: (EventKind.TIP_STOPS, EventKind.NORMAL_ZERO), Regime.FLIGHT: ()},
                     {**_BILATERAL, EventKind.NORMAL_ZERO: _LIFT, EventKind.STICK_LIFTS: _LIFT},
                     checked_at_slip_start=(EventKind.NORMAL_ZERO,))

#: Every law by its `normal=` name.
LAWS: Mapping[str, LawSpec] = MappingProxyType({spec.name: spec for spec in (SIGNED, ABS, UNILATERAL)})
NORMAL_MODES = tuple(LAWS)


def unknown_law(normal: str) -> str:
    """The one-line error for a `normal=` that names no law."""
    names = [repr(name) for name in NORMAL_MODES]
    return f"unknown normal-force mode {normal!r} — use {', '.join(names[:-1])} or {names[-1]}"


@runtime_checkable
class ContactForces(Protocol):
    """What an engine's own force formulation of a law provides (the reference's `contact.ContactModel`).

    The fast engine's numba functions in `fast_laws` play the same roles: `stick_margins` (switch margins),
    `rhs` (slip forces inside the equations of motion), `slip_sign` (sigma), `decide`.
    """

    spec: LawSpec

    def stick_forces(self, t: float, delta: float, theta_dot: float) -> tuple[float, float]:
        """(f, N) the ground supplies to hold the tip."""
        ...

    def slip_forces(self, delta: float, theta_dot: float, direction: int, sigma: float) -> tuple[float, float]:
        """(f, N) while the tip slides in `direction`."""
        ...

    def switch_margins(self, t: float, delta: float, theta_dot: float) -> tuple[float, float]:
        """The stick -> slip (backward, forward) event values."""
        ...

    def slip_sigma(self, delta: float, theta_dot: float) -> float:
        """sigma at the start of a slip (sign of N under an |N| law, else 1)."""
        ...

    def decide(self, t: float, delta: float, theta_dot: float, ended: Regime | None = None) -> Regime:
        """The regime from rest; `ended` is the slip that just stopped."""
        ...
