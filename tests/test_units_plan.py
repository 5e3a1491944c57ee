"""SI quantity parsing and the sweep plan."""

import pytest

from labrig.errors import LabrigError
from labrig.plan import SweepPlan, step_id
from labrig.units import parse_quantity


@pytest.mark.parametrize(("text", "unit", "value"), [
    ("10k", "Hz", 10e3), ("10kHz", "Hz", 10e3), ("100 kHz", "Hz", 100e3), ("1MHz", "Hz", 1e6),
    ("2ms", "s", 2e-3), ("0.5s", "s", 0.5), ("2m", "s", 2e-3), ("75", "V", 75.0), ("75V", "V", 75.0),
    ("1e3", "Hz", 1e3), ("-3.5", "V", -3.5),
])
def test_parse_quantity(text, unit, value):
    assert parse_quantity(text, unit) == pytest.approx(value)


@pytest.mark.parametrize("text", ["abc", "10kV", "", "1..2k", "10 k Hz"])
def test_parse_quantity_rejects_with_a_fix(text):
    with pytest.raises(LabrigError, match="e.g. 10k"):
        parse_quantity(text, "Hz", "--start")


def test_default_plan_is_the_papers():
    plan = SweepPlan()
    freqs = plan.frequencies()
    assert plan.n_frequencies == 91 and freqs[0] == 10e3 and freqs[-1] == 100e3
    assert plan.n_steps == 273 and plan.volts == 75


def test_orders_visit_every_frequency_once_per_repeat():
    for order in ("ascending", "descending", "shuffled", "alternating"):
        plan = SweepPlan(start_hz=10e3, stop_hz=20e3, step_hz=1e3, repeats=3, order=order, seed=4)
        steps = plan.steps()
        ids = [s.step_id for s in steps]
        assert len(ids) == len(set(ids)) == 33
        for run in (1, 2, 3):
            assert sorted(s.freq_hz for s in steps if s.run == run) == list(plan.frequencies())
    alternating = SweepPlan(start_hz=10e3, stop_hz=12e3, step_hz=1e3, repeats=2, order="alternating").steps()
    assert [s.freq_hz for s in alternating] == [10e3, 11e3, 12e3, 12e3, 11e3, 10e3]


def test_shuffled_order_is_reproducible_from_its_seed():
    a = SweepPlan(order="shuffled", seed=7).steps()
    b = SweepPlan(order="shuffled", seed=7).steps()
    c = SweepPlan(order="shuffled", seed=8).steps()
    assert a == b and a != c


def test_step_ids_are_stable_and_distinct():
    assert step_id(1, 35000) == "r01_0035000Hz"
    assert step_id(2, 35000.5) != step_id(2, 35000)


def test_plan_rejects_stop_below_start():
    with pytest.raises(ValueError, match="below start"):
        SweepPlan(start_hz=50e3, stop_hz=10e3)
