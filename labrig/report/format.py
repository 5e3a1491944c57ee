"""Numbers as the report prints them: kHz for frequencies, mm/s for speeds, blanks for missing values."""

from __future__ import annotations

import math


def _missing(value: float | None) -> bool:
    return value is None or (isinstance(value, float) and not math.isfinite(value))


def khz(value_hz: float | None, digits: int = 2) -> str:
    return "—" if _missing(value_hz) else f"{value_hz / 1e3:.{digits}f}"


def number(value: float | None, digits: int = 2) -> str:
    return "—" if _missing(value) else f"{value:.{digits}f}"


def signed(value: float | None, digits: int = 2) -> str:
    return "—" if _missing(value) else f"{value:+.{digits}f}"


def with_error(value: float | None, error: float | None, digits: int = 2) -> str:
    """'value ± error', or just the value when there is no error; an error too small for `digits` is shown as
    '± <0.01' (never '± 0.00', which would claim an exact value)."""
    if _missing(value):
        return "—"
    if _missing(error) or error == 0:
        return f"{value:.{digits}f}"
    if abs(error) < 0.5 * 10.0**-digits:
        return f"{value:.{digits}f} ± <{10.0**-digits:.{digits}f}"
    return f"{value:.{digits}f} ± {error:.{digits}f}"


def sig(value: float | None, digits: int = 4) -> str:
    """A physical constant to `digits` significant figures."""
    return "—" if _missing(value) else f"{value:.{digits}g}"


def percent(value: float | None, digits: int = 1) -> str:
    return "—" if _missing(value) else f"{100 * value:+.{digits}f} %"
