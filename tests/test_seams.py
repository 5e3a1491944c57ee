"""Issue 19 item 7: one ValidationError → one line, one prediction grid for nominal and fitted models."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from labrig.predictions import FINE_GRID_HZ, prediction_grid, prediction_table
from labrig.validation import one_line


class _Inner(BaseModel):
    model_config = ConfigDict(extra="forbid")
    gain_v_per_v: float = Field(gt=0)


class _Outer(BaseModel):
    model_config = ConfigDict(extra="forbid")
    amplifier: _Inner
    start_hz: float = Field(1.0, gt=0)


def _error(**data) -> ValidationError:
    with pytest.raises(ValidationError) as info:
        _Outer(**data)
    return info.value


def test_a_misspelt_key_is_named_before_the_field_it_leaves_missing():
    text = one_line(_error(amplifier={"gain_v_per_vv": 20}))
    assert text == "unknown field(s) amplifier.gain_v_per_vv"


def test_missing_then_first_error_with_user_facing_names():
    assert one_line(_error()) == "missing field(s): amplifier: Field required"
    text = one_line(_error(amplifier={"gain_v_per_v": 1}, start_hz=0), {"start_hz": "--start"})
    assert text == "--start: Input should be greater than 0" and "\n" not in text


def test_nominal_and_fitted_tables_share_one_grid():
    from labrig import sweep
    from labrig.report import session_fit

    assert not hasattr(session_fit, "FINE_GRID_HZ") and not hasattr(sweep, "FINE_GRID_HZ")
    plan = np.arange(10e3, 20e3 + 1, 1e3)
    whole = prediction_table(lambda f: f * 0 + 1.0, plan)
    assert list(whole["grid"].unique()) == ["plan", "fine"]
    fine = whole[whole["grid"] == "fine"]["freq_hz"].to_numpy()
    assert np.allclose(np.diff(fine), FINE_GRID_HZ) and fine[0] == 10e3 and fine[-1] == 20e3
    part_plan, part_fine = prediction_grid(plan, 12e3, 15e3)
    assert list(part_plan) == [12e3, 13e3, 14e3, 15e3]
    assert set(part_fine) <= set(fine)  # a range-limited fit lies on the same grid as the nominal curve
