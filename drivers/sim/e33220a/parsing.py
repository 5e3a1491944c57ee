"""SCPI lexical rules of the 33220A: keywords, messages, numbers with unit suffixes, and the error texts."""

from __future__ import annotations

import math
import re

#: SCPI and 33220A error numbers -> text (User's Guide, "Error Messages"; standard SCPI texts).
ERROR_TEXT: dict[int, str] = {
    -101: "Invalid character",
    -102: "Syntax error",
    -103: "Invalid separator",
    -104: "Data type error",
    -108: "Parameter not allowed",
    -109: "Missing parameter",
    -112: "Program mnemonic too long",
    -113: "Undefined header",
    -123: "Exponent too large",
    -131: "Invalid suffix",
    -138: "Suffix not allowed",
    -144: "Character data too long",
    -151: "Invalid string data",
    -161: "Invalid block data",
    -203: "Command protected",
    -211: "Trigger ignored",
    -221: "Settings conflict",
    -222: "Data out of range",
    -223: "Too much data",
    -224: "Illegal parameter value",
    -350: "Queue overflow",
    -410: "Query INTERRUPTED",
    -420: "Query UNTERMINATED",
    781: "Not enough memory to store new arb waveform; use DATA:DELETE",
    782: "Cannot overwrite a built-in waveform",
    785: "Specified arb waveform does not exist",
    786: "Not able to delete a built-in arb waveform",
    787: "Not able to delete the currently selected active arb waveform",
    788: "Cannot copy to VOLATILE arb waveform",
    800: "Block length must be even",
    810: "State has not been stored",
}

#: Unit suffix tables (suffix -> multiplier); "" is the bare number.
FREQUENCY = {"": 1.0, "HZ": 1.0, "KHZ": 1e3, "MHZ": 1e6, "MAHZ": 1e6}  # SCPI: MHZ is megahertz
TIME = {"": 1.0, "S": 1.0, "MS": 1e-3, "US": 1e-6, "NS": 1e-9, "KS": 1e3}
VOLTS = {"": 1.0, "V": 1.0, "MV": 1e-3}
OHMS = {"": 1.0, "OHM": 1.0, "KOHM": 1e3, "MAOHM": 1e6}
PERCENT = {"": 1.0, "PCT": 1.0}
ANGLE = {"": 1.0, "DEG": 1.0, "RAD": 1.0}  # converted by the handler (see angle_value)
PLAIN = {"": 1.0}
#: Amplitude suffixes: unit -> (multiplier, amplitude unit the number is in).
LEVEL_SUFFIXES = {
    "VPP": (1.0, "VPP"), "MVPP": (1e-3, "VPP"), "VRMS": (1.0, "VRMS"), "MVRMS": (1e-3, "VRMS"),
    "DBM": (1.0, "DBM"), "V": (1.0, None), "MV": (1e-3, None), "": (1.0, None),
}

_NUMBER = re.compile(r"([+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)[ \t]*([A-Za-z]*)")
MNEMONIC = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
MAX_MNEMONIC = 12


class CommandError(Exception):
    """A command could not be executed: queue `code` (and stop the message if it is a command error)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def upper(text: str) -> str:
    """ASCII-only upper case, so that e.g. a dotless ı never turns into a keyword letter."""
    return text.upper() if text.isascii() else text


def short_form(keyword: str) -> str:
    """The short form of a mnemonic such as `SINusoid` -> `SIN`."""
    return "".join(ch for ch in keyword if not ch.islower())


def keyword_matches(token: str, keyword: str) -> bool:
    """SCPI keyword rule: exactly the short form (uppercase part) or the long form, any case."""
    return token.isascii() and token.upper() in (short_form(keyword), keyword.upper())


def nr3(value: float) -> str:
    """Format as the 33220A's NR3 reply, e.g. `+1.000000000000000E+04`."""
    return f"{value:+.15E}"


def round_digits(value: float, digits: int, floor: float = 0.0) -> float:
    """Round to `digits` significant digits, but never finer than `floor` (the front panel's resolution)."""
    if value == 0 or not math.isfinite(value):
        return value
    step = 10.0 ** (math.floor(math.log10(abs(value))) - digits + 1)
    step = max(step, floor)
    return round(round(value / step) * step, 12)


def limit_word(text: str) -> str | None:
    """`MIN`/`MAX`/`DEF` (short or long) as MIN/MAX/DEF, else None."""
    word = upper(text)
    for keyword in ("MINimum", "MAXimum", "DEFault"):
        if keyword_matches(word, keyword):
            return short_form(keyword)
    return None


def split_number(text: str) -> tuple[float, str]:
    """`2 KHZ` -> (2.0, 'KHZ'); raises the SCPI error a non-number would."""
    match = _NUMBER.fullmatch(text)
    if match is None:
        if MNEMONIC.fullmatch(text):
            raise CommandError(-224)
        raise CommandError(-104)
    number, suffix = match.groups()
    return float(number), suffix.upper()  # 1e999 is inf: clipped like any out-of-range value


def number(text: str, units: dict[str, float]) -> float:
    """A plain numeric parameter with an allowed suffix (MIN/MAX/DEF handled by the caller)."""
    value, suffix = split_number(text)
    if suffix not in units:
        raise CommandError(-131 if suffix else -104)
    return value * units[suffix]


def boolean(text: str) -> bool:
    """SCPI boolean as the 33220A takes it: ON, OFF, 1 or 0 (anything else is -224)."""
    word = upper(text)
    if word in ("ON", "1"):
        return True
    if word in ("OFF", "0"):
        return False
    raise CommandError(-224)


def block_end(text: str, start: int) -> int | None:
    """If a definite-length block `#<n><length><bytes>` starts at `start`, the index just after it."""
    if start + 2 > len(text) or text[start] != "#" or text[start + 1] not in "123456789":
        return None
    digits = int(text[start + 1])
    length_text = text[start + 2:start + 2 + digits]
    if len(length_text) != digits or not (length_text.isascii() and length_text.isdigit()):
        return None
    return min(len(text), start + 2 + digits + int(length_text))


def _split(text: str, separator: str) -> list[str]:
    """Split on `separator` outside double-quoted strings and binary blocks."""
    if '"' not in text and "#" not in text:
        return text.split(separator)  # the common case, in C
    parts, current, quoted, i = [], [], False, 0
    while i < len(text):
        ch = text[i]
        end = None if quoted else block_end(text, i)
        if end is not None:
            current.append(text[i:end])
            i = end
            continue
        if ch == '"':
            quoted = not quoted
        if ch == separator and not quoted:
            parts.append("".join(current))
            current = []
        else:
            current.append(ch)
        i += 1
    parts.append("".join(current))
    return parts


def split_commands(line: str) -> list[str]:
    """Split a message on `;` outside double-quoted strings and binary blocks."""
    return _split(line, ";")


def split_header(command: str) -> tuple[str, list[str]]:
    """`VOLT:OFFS 1.5` -> (`VOLT:OFFS`, [`1.5`]); parameters are comma-separated (outside quotes), stripped."""
    pieces = command.split(None, 1)
    if not pieces:
        raise CommandError(-102)
    header = pieces[0]
    if len(pieces) == 1:
        return header, []
    return header, [param.strip() for param in _split(pieces[1], ",")]


def string_param(text: str) -> str:
    """A quoted SCPI string (`"abc"` or `'abc'`, doubled quotes escape) -> its content."""
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'":
        quote = text[0]
        return text[1:-1].replace(quote * 2, quote)
    raise CommandError(-151)
