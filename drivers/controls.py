"""Declarative instrument settings in the PyMeasure style: a query, a command and a validator per property.

The validator runs before anything is sent (`LimitExceeded`, nothing sent); setting goes through the
instrument's checked write (error queue drained), reading through a typed query.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from labrig.drivers.errors import BadReply, LimitExceeded


class Settable(Protocol):
    """What a control needs from its instrument: a checked write of a setting and a plain query."""

    def _set(self, key: str, command: str) -> None: ...

    def _query(self, command: str) -> str: ...


Validator = Callable[[Any], str]
Parser = Callable[[str], Any]


class Control:
    """A property whose value is validated, then written as `set_cmd % wire_text`, and read with `get_cmd`."""

    def __init__(self, get_cmd: str, set_cmd: str, doc: str, validator: Validator, parse: Parser,
                 key: str | None = None) -> None:
        self.get_cmd, self.set_cmd = get_cmd, set_cmd
        self.validator, self.parse = validator, parse
        self.key = key or get_cmd.rstrip("?")
        self.__doc__ = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, instrument: Settable | None, owner: type) -> Any:
        if instrument is None:
            return self
        reply = instrument._query(self.get_cmd)
        try:
            return self.parse(reply)
        except (ValueError, KeyError):
            raise BadReply(f"the reply to {self.get_cmd!r} ({reply[:60]!r}) is not a valid {self.name}",
                           "check that the resource is the right instrument, then retry") from None

    def __set__(self, instrument: Settable, value: Any) -> None:
        instrument._set(self.key, self.set_cmd % self.validator(value))

    def check(self, value: Any) -> str:
        """Validate `value` without sending anything; returns the text that would be sent."""
        return self.validator(value)


def keywords(what: str, *forms: tuple[str, str]) -> Validator:
    """Accept one of the (short, long) keyword `forms` in any case, e.g. ("TRIG", "TRIGGERED"); sends the short."""
    def validate(value: Any) -> str:
        word = str(value).strip().upper()
        for short, long in forms:
            if word in (short, long):
                return short
        names = ", ".join(short for short, _ in forms)
        raise LimitExceeded(f"{what} {value!r} is not one of {names}", f"use one of {names}; nothing was sent")
    return validate


def in_range(what: str, low: float, high: float, unit: str = "", *, integer: bool = False,
             allow_inf: bool = False) -> Validator:
    """Accept a finite number within [low, high] (an integer if asked; math.inf as INF if allowed)."""
    def validate(value: Any) -> str:
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise LimitExceeded(f"{what} {value!r} is not a number", "give a number; nothing was sent") from None
        if allow_inf and math.isinf(number) and number > 0:
            return "INF"
        if not (math.isfinite(number) and low <= number <= high):
            more = " (or math.inf)" if allow_inf else ""
            raise LimitExceeded(f"{what} {number:g}{unit} is outside {low:g}–{high:g}{unit}{more}",
                                f"choose a {what} within that range; nothing was sent")
        if integer and number != int(number):
            raise LimitExceeded(f"{what} {number:g} is not a whole number", "give an integer; nothing was sent")
        return str(int(number)) if integer else format(number, ".15g")
    return validate


def on_off(what: str) -> Validator:
    def validate(value: Any) -> str:
        if isinstance(value, bool):
            return "ON" if value else "OFF"
        raise LimitExceeded(f"{what} must be True or False, got {value!r}", "pass a bool; nothing was sent")
    return validate


def parse_bool(reply: str) -> bool:
    word = reply.strip().upper()
    if word in ("1", "ON"):
        return True
    if word in ("0", "OFF"):
        return False
    raise ValueError(reply)


def parse_count(reply: str) -> float:
    """An integer count, or math.inf for the unit's 9.9E+37 (INFinity)."""
    value = float(reply)
    return math.inf if value >= 9e37 else float(int(value))


def parse_word(reply: str) -> str:
    word = reply.strip().upper()
    if not word.isalpha():
        raise ValueError(reply)
    return word
