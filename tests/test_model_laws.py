"""One contact-law structure for both engines: the fast kernels and the reference follow `laws.LAWS`."""

from __future__ import annotations

import itertools
import math

import pytest

from labrig.analysis.errors import AnalysisError
from labrig.analysis.model import Drive, RobotParams, fast_laws, simulate
from labrig.analysis.model.fast import run_constants
from labrig.analysis.model.laws import (
    LAWS,
    NO_EVENT,
    NORMAL_MODES,
    SLIPS,
    ContactForces,
    Effect,
    EventKind,
    LawSpec,
    Transition,
)
from labrig.analysis.model.reference import ReferenceIntegrator
from labrig.analysis.model.regimes import Regime
from labrig.analysis.model.sweeps import _base_constants

ROBOT_60 = RobotParams(mass=0.27e-3, leg_length=2.7e-3, theta0=math.pi / 3, kappa=25.58, mu_s=0.36, mu_k=0.32)
CONTACT = (Regime.STICK, *SLIPS)
# states (G, phi, phi') around equilibrium: at rest, and leaning or swinging enough to slip either way
STATES = list(itertools.product((2.0, 9.8, 30.0), (-2e-3, 0.0, 2e-3), (-40.0, 0.0, 40.0)))


def _constants(normal: str) -> tuple:
    return run_constants(_base_constants(ROBOT_60, normal), 1e-8, 2 * math.pi * 35e3, 1.0, 0.0)


def test_the_kernels_integer_codes_are_the_specs() -> None:
    assert [fast_laws.EV_SLIP_BACKWARD, fast_laws.EV_SLIP_FORWARD, fast_laws.EV_TIP_STOPS,
            fast_laws.EV_NORMAL_ZERO, fast_laws.EV_STICK_LIFTS] == [int(k) for k in EventKind]
    assert fast_laws.EV_NONE == NO_EVENT and NO_EVENT not in [int(k) for k in EventKind]
    assert (fast_laws.STICK, fast_laws.FORWARD, fast_laws.BACKWARD, fast_laws.FLIGHT) == (0, 1, -1, 2)
    assert [fast_laws.STICK, fast_laws.FORWARD, fast_laws.BACKWARD, fast_laws.FLIGHT] == [
        int(Regime.STICK), int(Regime.FORWARD), int(Regime.BACKWARD), int(Regime.FLIGHT)]
    assert fast_laws.LAW_CODES == {name: spec.code for name, spec in LAWS.items()}
    assert len({spec.code for spec in LAWS.values()}) == len(LAWS)
    assert _constants("unilateral")[fast_laws._LAW] == LAWS["unilateral"].code


@pytest.mark.parametrize("normal", list(LAWS))
def test_fast_watched_events_are_the_specs(normal: str) -> None:
    spec, C = LAWS[normal], _constants(normal)
    for regime in CONTACT:
        kinds = tuple(k for k in fast_laws.watched(int(regime), C) if k != NO_EVENT)
        assert kinds == tuple(int(k) for k in spec.watched[regime]), (normal, regime)
    assert (Regime.FLIGHT in spec.regimes) == spec.lifts_off == (normal == "unilateral")
    assert spec.watched.get(Regime.FLIGHT, ()) == ()  # flight runs in closed form to touchdown


def _expected_after(spec: LawSpec, kind: EventKind, regime: Regime, sig: float, state: tuple, C: tuple) -> tuple:
    """(regime, sig, tip from rest) the spec's transition gives, with the kernels' own decide / slip_sign."""
    G, phi, w = state
    transition = spec.transitions[kind]
    if transition.effect is Effect.FLIP_SIGMA:
        return int(regime), -sig, False
    if transition.effect is Effect.LIFT_OFF:
        return fast_laws.FLIGHT, 1.0, False
    new = int(transition.to) if transition.effect is Effect.SLIP else fast_laws.decide(G, phi, w, int(regime), C)
    return new, fast_laws.slip_sign(phi, w, C) if new != fast_laws.STICK else sig, new != fast_laws.STICK


@pytest.mark.parametrize("normal", list(LAWS))
def test_fast_after_event_follows_the_specs_transitions(normal: str) -> None:
    spec, C = LAWS[normal], _constants(normal)
    outcomes = set()
    for regime, state, sig in itertools.product(CONTACT, STATES, (1.0, -1.0)):
        G, phi, w = state
        qe = (1e-6, phi, 0.0 if regime == Regime.STICK else 0.01 * int(regime), w)
        for kind in spec.watched[regime]:
            new, sig_after, q, from_rest = fast_laws.after_event(int(kind), int(regime), sig, G, qe, C)
            assert (new, sig_after, from_rest) == _expected_after(spec, kind, regime, sig, state, C), (kind, regime)
            moved = spec.transitions[kind].effect in (Effect.SLIP, Effect.DECIDE)
            assert tuple(q) == ((qe[0], qe[1], 0.0, qe[3]) if moved else qe)
            outcomes.add((regime, new))
    # the states reach every change the law allows, so the check above is not vacuous
    assert {(Regime(a), Regime(b)) for a, b in outcomes if a != b} == {
        pair for pair in spec.switches() if pair[0] != Regime.FLIGHT}


@pytest.mark.parametrize("normal", list(LAWS))
def test_the_reference_watches_the_specs_events_plus_its_breakdown(normal: str) -> None:
    spec = LAWS[normal]
    run = ReferenceIntegrator(ROBOT_60, Drive.from_hz(1e-8, 35e3), 1e-4, normal)
    assert isinstance(run.contact, ContactForces)  # every method the protocol names
    assert run.contact.spec is spec
    kinds, events = run._stick_events()
    assert kinds == [*spec.watched[Regime.STICK], "breakdown"] and len(events) == len(kinds)
    for direction in (1, -1):
        kinds, events = run._slip_events(direction, 1.0)
        assert kinds == [*spec.watched[Regime(direction)], "breakdown"] and len(events) == len(kinds)
        assert all(event.terminal for event in events)


@pytest.mark.parametrize(("normal", "freq"), [("signed", 82e3), ("abs", 35e3), ("unilateral", 35e3)])
def test_the_reference_only_switches_as_its_law_allows(normal: str, freq: float) -> None:
    run = simulate(ROBOT_60, Drive.from_hz(1e-8, freq), 1e-3, normal=normal)
    seen = {(e.before, e.after) for e in run.events}
    assert seen and seen <= LAWS[normal].switches()
    assert (Regime.FLIGHT in set(run.regime)) == LAWS[normal].lifts_off


def test_the_abs_law_flips_sigma_and_only_it() -> None:
    assert [name for name, spec in LAWS.items() if spec.abs_friction] == ["abs"]
    C = _constants("abs")
    assert {fast_laws.slip_sign(phi, w, C) for _G, phi, w in STATES} == {1.0, -1.0}
    assert {fast_laws.slip_sign(phi, w, _constants("signed")) for _G, phi, w in STATES} == {1.0}


@pytest.mark.parametrize(("change", "message"), [
    ({"transitions": {}}, "has no transition"),
    ({"transitions": {EventKind.SLIP_BACKWARD: Transition(Effect.DECIDE),
                      EventKind.SLIP_FORWARD: Transition(Effect.SLIP, Regime.FORWARD),
                      EventKind.TIP_STOPS: Transition(Effect.DECIDE)}}, "cannot fire in STICK"),
    ({"transitions": {**LAWS["signed"].transitions, EventKind.SLIP_FORWARD: Transition(Effect.SLIP)}},
     "slip direction"),
    ({"watched": {**LAWS["signed"].watched, Regime.FLIGHT: ()}}, "FLIGHT regime"),
    ({"watched": LAWS["abs"].watched, "transitions": LAWS["abs"].transitions}, "only an |N| friction law"),
    ({"checked_at_slip_start": (EventKind.NORMAL_ZERO,)}, "at its start"),
])
def test_an_inconsistent_law_is_rejected_when_it_is_defined(change: dict, message: str) -> None:
    signed = LAWS["signed"]
    fields = {"name": "new", "code": 9, "watched": signed.watched, "transitions": signed.transitions, **change}
    with pytest.raises(ValueError, match=message.replace("|", r"\|")):
        LawSpec(**fields)


def test_the_cli_offers_every_law_and_names_them_in_its_errors() -> None:
    from labrig.cli.model_options import NORMAL_HELP, check_normal
    from labrig.errors import LabrigError

    assert [check_normal(name) for name in NORMAL_MODES] == list(NORMAL_MODES)  # the CLI's list is laws.LAWS
    assert all(name in NORMAL_HELP for name in NORMAL_MODES)
    with pytest.raises(LabrigError, match="use signed, abs or unilateral"):
        check_normal("bilateral")
    with pytest.raises(AnalysisError, match="unknown normal-force mode 'bilateral' — use 'signed', 'abs' or"):
        ReferenceIntegrator(ROBOT_60, Drive.from_hz(1e-8, 35e3), 1e-4, "bilateral")
