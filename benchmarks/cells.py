"""How text that entries bring (names, families, errors) appears in every report format: one
escaping rule, so that a newline, a ``|``, a control character or HTML in a name is shown as
text and never interpreted (a Markdown row stays one row, a page runs no markup it was
handed, a terminal table stays aligned)."""

from __future__ import annotations

import html
import unicodedata
from collections.abc import Sequence

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def plain(text: object) -> str:
    """``text`` with every control, format or unassigned character (Unicode category C: a
    newline, a NUL byte, U+2028, a bidirectional override) shown as its escape."""
    out = []
    for char in str(text):
        if unicodedata.category(char).startswith("C"):
            code = ord(char)
            out.append(_NAMED.get(char) or (f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"))
        else:
            out.append(char)
    return "".join(out)


def html_text(text: object) -> str:
    """``text`` as HTML text (:func:`plain`, then ``<``, ``>``, ``&`` and quotes escaped)."""
    return html.escape(plain(text))


def markdown_text(text: object) -> str:
    """``text`` as Markdown prose: :func:`plain`, HTML escaped (a renderer that passes HTML
    through shows it); Markdown's own emphasis, links and code spans are kept."""
    return html.escape(plain(text), quote=False)


def markdown_cell(text: object) -> str:
    """``text`` as one Markdown table cell: :func:`plain`, HTML escaped (a renderer that
    passes HTML through shows it), ``|`` escaped. Markdown's own links and code spans in the
    text are kept."""
    return markdown_text(text).replace("|", "\\|")


def markdown_row(cells: Sequence[object]) -> str:
    """One Markdown table row of ``cells`` (:func:`markdown_cell` each)."""
    shown = (markdown_cell(c) for c in cells)
    return "|" + "|".join(f" {c} " if c else " " for c in shown) + "|"


def terminal_table(table: Sequence[Sequence[object]]) -> list[str]:
    """Aligned lines of a terminal table (its first row the heads, a rule under them), every
    cell :func:`plain`."""
    shown = [[plain(c) for c in row] for row in table]
    widths = [max(len(row[i]) for row in shown) for i in range(len(shown[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in shown]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines
