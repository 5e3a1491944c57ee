"""Small HTML building blocks for a self-contained page: escaping, tables, embedded images, the page shell."""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Sequence

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; color: #222;
       max-width: 1180px; margin: 1.5em auto; padding: 0 1em; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
h3 { margin-bottom: 0.3em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.55em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
figure { margin: 0.8em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.muted { color: #666; font-size: 0.9em; } .warn { color: #b35900; } .bad { color: #c00000; }
code { background: #f5f5f5; padding: 0 0.2em; }
details { margin: 0.4em 0; } summary { cursor: pointer; }
"""


def esc(value: object) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def figure(data: bytes, mime: str, alt: str, caption: str, figure_id: str) -> str:
    """An embedded image with its caption; `figure_id` names it in the page (and in exported files)."""
    return (f'<figure id="{esc(figure_id)}"><img src="{data_uri(data, mime)}" alt="{esc(alt)}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>")


Cell = str | tuple[str, str]  # text, or (text, css class)
#: What a row's cells are inferred as where texts and (text, class) pairs mix in one list literal.
AnyCell = Cell | Sequence[str]


def table(headers: Sequence[str], rows: Iterable[Sequence[AnyCell]], table_id: str | None = None,
          caption: str | None = None) -> str:
    """A plain table; a cell given as (text, class) gets that class (e.g. 'num' for right-aligned numbers)."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in rows)
    ident = f' id="{esc(table_id)}"' if table_id else ""
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    return f"<table{ident}>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _cell(cell: AnyCell) -> str:
    if isinstance(cell, tuple):
        text, cls = cell
        return f'<td class="{esc(cls)}">{esc(text)}</td>'
    if not isinstance(cell, str):
        raise TypeError(f"a table cell is a text or a (text, class) pair, not {cell!r}")
    return f"<td>{esc(cell)}</td>"


def key_values(pairs: Iterable[tuple[str, object]], table_id: str | None = None) -> str:
    """A two-column table of names and values."""
    return table(["", "value"], ((k, "" if v is None else str(v)) for k, v in pairs), table_id=table_id)


def page(title: str, body: str) -> str:
    """The whole document: no scripts, no external resources."""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{esc(title)}</title><style>{_CSS}</style></head>\n<body>\n{body}\n</body></html>\n")
