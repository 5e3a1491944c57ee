"""Parse quantities with SI prefixes and optional units, as the CLI accepts them (`10k`, `35kHz`, `2ms`)."""

from __future__ import annotations

import re

from labrig.errors import LabrigError

_PREFIXES = {
    "p": 1e-12, "n": 1e-9, "u": 1e-6, "µ": 1e-6, "m": 1e-3, "": 1.0,
    "k": 1e3, "K": 1e3, "M": 1e6, "G": 1e9,
}
_NUMBER = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"


def parse_quantity(text: str | float | int, unit: str, name: str = "value") -> float:
    """Return `text` in base SI units; `unit` is the expected unit symbol (Hz, s, V, ...), optional in `text`."""
    if isinstance(text, (int, float)):
        return float(text)
    raw = text.strip()
    match = re.fullmatch(rf"({_NUMBER})\s*([a-zA-Zµ]*)", raw)
    if match:
        number, suffix = match.groups()
        if suffix.lower().endswith(unit.lower()):
            suffix = suffix[: len(suffix) - len(unit)]
        if suffix in _PREFIXES:
            return float(number) * _PREFIXES[suffix]
    raise LabrigError(
        f"cannot read {name} {text!r}",
        f"give a number with an optional SI prefix and unit, e.g. 10k or 10k{unit} or 2.5m{unit}",
    )


def format_hz(freq_hz: float) -> str:
    """Human form of a frequency, in kHz with enough digits for 1 Hz steps."""
    return f"{freq_hz / 1e3:g} kHz"


def plural(count: int, noun: str) -> str:
    """`1 repeat`, `3 repeats`."""
    return f"{count} {noun}{'' if count == 1 else 's'}"
