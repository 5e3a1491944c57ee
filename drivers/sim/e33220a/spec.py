"""The declarative command tree: nodes bound to handler functions, and factories for plain settings.

A handler is a function `(inst, params) -> reply | None` where `inst` is the emulator core.  Handlers are
referenced as functions, never by name, so a misspelt handler fails at import; `check_tree` verifies the
whole tree (called by the tests and at import of the emulator).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from operator import attrgetter
from typing import TYPE_CHECKING, Literal, TypedDict, overload

from labrig.drivers.sim.e33220a.parsing import (
    MNEMONIC,
    CommandError,
    boolean,
    keyword_matches,
    limit_word,
    nr3,
    number,
    round_digits,
    short_form,
    upper,
)

if TYPE_CHECKING:
    from labrig.drivers.sim.e33220a.core import Core

Handler = Callable[["Core", list[str]], str | None]
Bound = float | Callable[["Core"], float]


class Handlers(TypedDict, total=False):
    """The `set`/`get` handlers a factory makes for one node (spread into `Node(...)`)."""

    set: Handler
    get: Handler


@dataclass(frozen=True)
class Node:
    """One node of the SCPI header tree; `set`/`get` are the handlers of the command and its query."""

    keyword: str
    children: tuple[Node, ...] = ()
    optional: bool = False
    set: Handler | None = None
    get: Handler | None = None


def check_tree(node: Node, path: str = "") -> int:
    """Raise ValueError for a malformed node (bad keyword, non-callable handler); returns the node count."""
    count = 1
    for child in node.children:
        where = f"{path}:{child.keyword}"
        if not MNEMONIC.fullmatch(child.keyword):
            raise ValueError(f"{where}: {child.keyword!r} is not a SCPI mnemonic")
        for handler in (child.set, child.get):
            if handler is not None and not callable(handler):
                raise ValueError(f"{where}: handler {handler!r} is not callable")
        if child.set is None and child.get is None and not child.children:
            raise ValueError(f"{where}: a leaf without handlers")
        count += check_tree(child, where)
    return count


def resolve(node: Node, tokens: list[str]) -> list[tuple[Node, bool]] | None:
    """Path of (node, typed) matching `tokens` below `node`, skipping optional nodes; None if none."""
    if not tokens:
        return []
    for child in node.children:
        if keyword_matches(tokens[0], child.keyword):
            rest = resolve(child, tokens[1:])
            if rest is not None:
                return [(child, True), *rest]
        if child.optional:
            rest = resolve(child, tokens)
            if rest:
                return [(child, False), *rest]
    return None


# ----- parameter helpers used by every subsystem -------------------------------------------------

@overload
def single(params: list[str], required: Literal[True] = True) -> str: ...
@overload
def single(params: list[str], required: bool) -> str | None: ...
def single(params: list[str], required: bool = True) -> str | None:
    """The one parameter of a command (-108 for more, -109 if required and missing)."""
    if len(params) > 1:
        raise CommandError(-108)
    if not params or params[0] == "":
        if required:
            raise CommandError(-109)
        return None
    return params[0]


def no_params(params: list[str]) -> None:
    if params:
        raise CommandError(-108)


def keyword(text: str | None, keywords: list[str] | tuple[str, ...]) -> str:
    """Match one of `keywords` (short or long form) and return its short form; -224 otherwise."""
    for option in keywords:
        if text is not None and keyword_matches(text, option):
            return short_form(option)
    raise CommandError(-224)


def bound(value: Bound, inst: Core) -> float:
    return value(inst) if callable(value) else value


def numeric_value(inst: Core, text: str, units: dict[str, float], low: float, high: float,
                  default: float) -> float:
    """A number with an allowed suffix or MIN/MAX/DEF, clipped to [low, high] with -222."""
    word = limit_word(text)
    if word == "MIN":
        return low
    if word == "MAX":
        return high
    if word == "DEF":
        return default
    return inst.clip(number(text, units), low, high)


def limit_query(params: list[str], low: float, high: float) -> float | None:
    """For `X? [MIN|MAX]` queries: the limit asked for, or None for a plain query."""
    word = single(params, required=False)
    if word is None:
        return None
    asked = limit_word(word)
    if asked == "MIN":
        return low
    if asked == "MAX":
        return high
    raise CommandError(-224)


# ----- factories for settings that are one state field ------------------------------------------

def _setter_of(path: str) -> Callable[[object, object], None]:
    *parents, leaf = path.split(".")

    def assign(state: object, value: object) -> None:
        target = attrgetter(".".join(parents))(state) if parents else state
        setattr(target, leaf, value)
    return assign


def numeric(path: str, units: dict[str, float], low: Bound, high: Bound, default: Bound, *,
            digits: int | None = None, integer: bool = False, after: Callable[[Core], None] | None = None,
            allow_inf: bool = False) -> Handlers:
    """`set`/`get` handlers for a numeric field of the settings (`path` like `burst.period_s`)."""
    read, write = attrgetter(path), _setter_of(path)

    def set_value(inst: Core, params: list[str]) -> None:
        text = single(params)
        if allow_inf and upper(text) in ("INF", "INFINITY"):
            value = math.inf
        else:
            low_v, high_v = bound(low, inst), bound(high, inst)
            value = numeric_value(inst, text, units, low_v, high_v, bound(default, inst))
            if integer:
                value = float(round(value))
            elif digits:
                value = round_digits(value, digits)
        write(inst.state, value)
        if after is not None:
            after(inst)

    def get_value(inst: Core, params: list[str]) -> str:
        asked = limit_query(params, bound(low, inst), bound(high, inst))
        value = read(inst.state) if asked is None else asked
        if math.isinf(value):
            return "9.9E+37"
        return f"{int(value):+d}" if integer else nr3(value)

    return {"set": set_value, "get": get_value}


def choice(path: str, options: tuple[str, ...], *, after: Callable[[Core], None] | None = None,
           ) -> Handlers:
    """`set`/`get` handlers for a keyword field; the query answers the short form."""
    read, write = attrgetter(path), _setter_of(path)

    def set_value(inst: Core, params: list[str]) -> None:
        write(inst.state, keyword(single(params), options))
        if after is not None:
            after(inst)

    def get_value(inst: Core, params: list[str]) -> str:
        no_params(params)
        return str(read(inst.state))

    return {"set": set_value, "get": get_value}


def _holder(inst: Core, core: bool) -> object:
    """Where a field lives: the stored settings (`inst.state`, saved by *SAV) or the core itself (registers)."""
    return inst if core else inst.state


def flag(path: str, *, after: Callable[[Core], None] | None = None, core: bool = False) -> Handlers:
    """`set`/`get` handlers for an ON/OFF field; the query answers 0 or 1."""
    read, write = attrgetter(path), _setter_of(path)

    def set_value(inst: Core, params: list[str]) -> None:
        write(_holder(inst, core), boolean(single(params)))
        if after is not None:
            after(inst)

    def get_value(inst: Core, params: list[str]) -> str:
        no_params(params)
        return "1" if read(_holder(inst, core)) else "0"

    return {"set": set_value, "get": get_value}


def register(attr: str, maximum: int, *, mask: int = -1) -> Handlers:
    """`set`/`get` handlers for an enable register of the core (0..maximum, -222 outside; `mask` drops bits)."""
    def set_value(inst: Core, params: list[str]) -> None:
        text = single(params)
        try:
            value = round(float(text))
        except ValueError:
            raise CommandError(-104) from None
        if not 0 <= value <= maximum:
            raise CommandError(-222)
        setattr(inst, attr, value & mask)

    def get_value(inst: Core, params: list[str]) -> str:
        no_params(params)
        return f"{getattr(inst, attr):+d}"

    return {"set": set_value, "get": get_value}


def answer(reply: str | Callable[[Core], str]) -> Handler:
    """Query handler of a query without parameters: a fixed reply, or one read from the core."""
    def get_value(inst: Core, params: list[str]) -> str:
        no_params(params)
        return reply(inst) if callable(reply) else reply
    return get_value


def action(do: Callable[[Core], None]) -> Handler:
    """Handler of a command without parameters that does `do(inst)`."""
    def run(inst: Core, params: list[str]) -> None:
        no_params(params)
        do(inst)
    return run


def event_register(attr: str) -> Handler:
    """Query handler of an event register of the core: answers its value and clears it (reading is destructive)."""
    def get_value(inst: Core, params: list[str]) -> str:
        no_params(params)
        value = getattr(inst, attr)
        setattr(inst, attr, 0)
        return f"{value:+d}"
    return get_value
