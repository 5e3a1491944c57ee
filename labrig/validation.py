"""One line from a pydantic `ValidationError`: the wording every config, plan and option error shares."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # no pydantic import at start-up: the CLI's help must come fast
    from pydantic import ValidationError


def _where(loc: tuple, names: Mapping[str, str]) -> str:
    dotted = ".".join(str(part) for part in loc)
    return names.get(dotted, dotted)


def one_line(error: ValidationError, names: Mapping[str, str] | None = None) -> str:
    """The main problem of `error` on one line: unknown keys first (a misspelt key also makes its intended
    field "missing", which would hide the cause), then missing ones, then the first other error.

    `names` maps a field's dotted location to the name the user typed (e.g. `start_hz` → `--start`).
    """
    names = names or {}
    errors = error.errors()
    unknown = [_where(e["loc"], names) for e in errors if e["type"] == "extra_forbidden" and e["loc"]]
    if unknown:
        return f"unknown field(s) {', '.join(unknown)}"
    missing = [_where(e["loc"], names) for e in errors if e["type"] == "missing" and e["loc"]]
    if missing:
        return "missing field(s): " + ", ".join(f"{name}: Field required" for name in missing)
    first = errors[0]
    where = _where(first["loc"], names)
    message = " ".join(str(first["msg"]).split()).removeprefix("Value error, ")
    return f"{where}: {message}" if where else message
