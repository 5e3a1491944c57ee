"""Text from a file, a socket or an instrument made safe to print on a terminal.

rich's `escape` stops markup (`[red]`) but passes terminal control sequences through (it drops only BEL, BS, VT,
FF and CR when rendering): a `robot_name` or `status_detail` holding `\\x1b[2J` (clear screen) or an OSC sequence
(`\\x1b]0;title\\x07`, `\\x1b]8;;url\\x1b\\\\` hyperlinks) would reach the terminal raw. `printable` writes every
control character (C0, DEL, C1), and the bidirectional overrides that reorder what is shown, as a visible
`\\xNN`/`\\uNNNN` escape instead; `shown` does that and escapes the markup.
"""

from __future__ import annotations

import re

from rich.markup import escape

#: C0 controls (tab and newline included: one value is one line), DEL, C1 controls, and the bidi controls.
_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def _visible(match: re.Match[str]) -> str:
    code = ord(match.group(0))
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    """`text` as a string with every control character written as a visible escape (`\\x1b`, `\\u202e`)."""
    return _CONTROL.sub(_visible, str(text))


def shown(text: object) -> str:
    """`printable(text)` with rich markup escaped: what to put in a rich string for a value read from a file."""
    return escape(printable(text))


__all__ = ["printable", "shown"]
