"""The one HTML page template of the reports: self-contained (styles, script and figures
inline, no request leaves the page), with tables that sort on a click of their header."""

from __future__ import annotations

import base64
from collections.abc import Sequence

from fdigym.benchmarks.cells import html_text

_STYLE = (
    "body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}"
    "table{border-collapse:collapse;margin:1em 0}"
    "td,th{border:1px solid #bbb;padding:3px 7px;font-size:13px;text-align:right}"
    "td:nth-child(2),th:nth-child(2){text-align:left}"
    "table.sortable th{cursor:pointer;background:#f2f2f2;user-select:none}"
    "th[aria-sort=ascending]::after{content:' \\25B2'}"
    "th[aria-sort=descending]::after{content:' \\25BC'}"
    "tfoot td{color:#555;font-style:italic}"
    "figure{margin:1.5em 0}figure img{max-width:100%}"
    "figcaption{font-size:13px;color:#444;max-width:900px}"
    "details{margin:.4em 0}summary{cursor:pointer}"
)
# Sorting: numbers by their data-value (missing values last), text alphabetically.
_SCRIPT = """
document.querySelectorAll('table.sortable').forEach(function (table) {
  var heads = table.tHead.rows[0].cells;
  Array.prototype.forEach.call(heads, function (th, col) {
    th.addEventListener('click', function () {
      var ascending = th.getAttribute('aria-sort') !== 'ascending';
      Array.prototype.forEach.call(heads, function (h) { h.removeAttribute('aria-sort'); });
      th.setAttribute('aria-sort', ascending ? 'ascending' : 'descending');
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      var key = function (row) {
        var cell = row.cells[col];
        var v = cell.getAttribute('data-value');
        if (v === null) { return cell.textContent; }
        return v === '' ? null : parseFloat(v);
      };
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null) { return y === null ? 0 : 1; }
        if (y === null) { return -1; }
        var order = (typeof x === 'number') ? x - y : String(x).localeCompare(String(y));
        return ascending ? order : -order;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""


def cell(text: str, value: float | None = None, numeric: bool = False) -> str:
    """A table cell; numeric cells carry their value for sorting (empty when missing)."""
    if not numeric:
        return f"<td>{html_text(text)}</td>"
    data = "" if value is None else repr(float(value))
    return f"<td data-value='{data}'>{html_text(text)}</td>"


def sortable_table(
    table_id: str, heads: Sequence[str], rows: Sequence[str], foot: Sequence[str] = ()
) -> str:
    """A table whose columns sort on a click of their header; ``rows`` and ``foot`` are
    ``<tr>`` strings (the foot, for bounds and failures, stays below)."""
    head = "".join(f"<th scope='col'>{html_text(h)}</th>" for h in heads)
    tfoot = f"<tfoot>{''.join(foot)}</tfoot>" if foot else ""
    return (
        f"<table class='sortable' id='{html_text(table_id)}'><thead><tr>{head}</tr></thead>"
        f"<tbody>{''.join(rows)}</tbody>{tfoot}</table>"
    )


def svg_figure(name: str, svg: bytes, caption: str) -> str:
    """An SVG figure inline (as a data URI: its ids cannot clash with other figures')."""
    data = base64.b64encode(svg).decode()
    return (
        f"<figure id='{html_text(name)}'><img alt='{html_text(caption)}' "
        f"src='data:image/svg+xml;base64,{data}'/><figcaption>{html_text(caption)}"
        "</figcaption></figure>"
    )


def page(title: str, body: str) -> str:
    """A whole page: the shared style and sorting script around ``body``."""
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html_text(title)}</title><style>{_STYLE}</style></head><body>"
        f"<h1>{html_text(title)}</h1>{body}<script>{_SCRIPT}</script></body></html>"
    )
