"""Numbers as the report prints them: kHz for frequencies, mm/s for speeds, blanks for missing values."""

from __future__ import annotations

import math


def _finite(value: float | None) -> float | None:
    """The value, or None for a missing, NaN or infinite one (all printed as a blank)."""
    return None if value is None or not math.isfinite(value) else value


def khz(value_hz: float | None, digits: int = 2) -> str:
    value = _finite(value_hz)
    return "—" if value is None else f"{value / 1e3:.{digits}f}"


def number(value: float | None, digits: int = 2) -> str:
    finite = _finite(value)
    return "—" if finite is None else f"{finite:.{digits}f}"


def signed(value: float | None, digits: int = 2) -> str:
    finite = _finite(value)
    return "—" if finite is None else f"{finite:+.{digits}f}"


def with_error(value: float | None, error: float | None, digits: int = 2) -> str:
    """'value ± error', or just the value when there is no error; an error too small for `digits` is shown as
    '± <0.01' (never '± 0.00', which would claim an exact value)."""
    if (finite := _finite(value)) is None:
        return "—"
    value = finite
    if (error := _finite(error)) is None or error == 0:
        return f"{value:.{digits}f}"
    if abs(error) < 0.5 * 10.0**-digits:
        return f"{value:.{digits}f} ± <{10.0**-digits:.{digits}f}"
    return f"{value:.{digits}f} ± {error:.{digits}f}"


def sig(value: float | None, digits: int = 4) -> str:
    """A physical constant to `digits` significant figures."""
    finite = _finite(value)
    return "—" if finite is None else f"{finite:.{digits}g}"


def percent(value: float | None, digits: int = 1) -> str:
    finite = _finite(value)
    return "—" if finite is None else f"{100 * finite:+.{digits}f} %"
