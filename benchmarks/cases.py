"""The case table of a designed suite (``paper``): its episodes are a fixed design, not a
sample, so each case's outcome is shown per entry and the score is exact (no bootstrap
interval)."""

from __future__ import annotations

from collections.abc import Sequence

from fdigym.benchmarks.cells import html_text, markdown_row
from fdigym.benchmarks.references import REFERENCES
from fdigym.benchmarks.scoring import usable_bound
from fdigym.benchmarks.seeds import replica_of
from fdigym.envs.core import Episode
from fdigym.metrics import within_deadline

#: What each cell of the table says.
CASE_CODES = {
    "hit": "✓",
    "late": "late",
    "missed": "–",
    "false_alarm": "FA",
}
CASE_CAPTION = (
    "Every designed case of the suite, per entry (in rank order) and reference: ✓ isolated "
    "within the deadline (a fault-free case: never declared), late: isolated after it, "
    "✗ X: declared X (another component), –: never declared, FA: declared before onset or "
    "in a fault-free case. The cases are a design, not a sample: the score is exact and has "
    "no interval."
)


def case_label(episode: Episode) -> str:
    """A designed case as a reader names it: the fault, its size, the operating point."""
    where = f"at OP{episode.operating_point:g}"
    if not episode.faults:
        return f"no fault {where}"
    f = episode.faults[0]
    size = "" if f.magnitude is None else f" {100 * f.magnitude:+g} %"
    extra = f" ({f.period:g} s)" if f.period else ""
    return f"{f.component} {f.shape}{size}{extra} {where}"


def case_code(columns: dict, k: int, episode: Episode, deadline: float) -> str:
    """The cell of episode ``k`` of an entry's (or a reference's) per-episode ``columns``."""
    outcome = columns["outcome"][k]
    delay = columns["delay"][k]
    if outcome == "correct_rejection":
        return CASE_CODES["hit"]
    if outcome == "correct":
        late = delay is None or not within_deadline(delay, deadline)
        return CASE_CODES["late" if late else "hit"]
    if outcome == "wrong":
        return f"✗ {columns['declared'][k]}"
    return CASE_CODES.get(outcome, outcome)


def case_table(
    results: dict, names: Sequence[str], episodes: Sequence[Episode]
) -> tuple[list[str], list[list[str]]]:
    """Heads and rows of the case table: a row per case (``episodes``, the suite's resolved),
    a column per ``ok`` entry of ``names`` (replicas aside) and per computed reference."""
    deadline = float(results["suite"]["deadline_s"])
    columns = {
        n: results["isolators"][n]["episodes"]
        for n in names
        if results["isolators"].get(n, {}).get("status") == "ok" and replica_of(n) is None
    }
    for name in REFERENCES:
        bound = usable_bound(results, name)
        if bound is not None:
            columns[name] = bound["episodes"]
    rows = [
        [case_label(e), *(case_code(c, k, e, deadline) for c in columns.values())]
        for k, e in enumerate(episodes)
    ]
    return ["case", *columns], rows


def case_markdown(heads: list[str], rows: list[list[str]]) -> str:
    """The case table in Markdown, under its caption."""
    lines = [CASE_CAPTION, "", markdown_row(heads), "|" + "---|" * len(heads)]
    return "\n".join(lines + [markdown_row(r) for r in rows])


def case_html(heads: list[str], rows: list[list[str]]) -> str:
    """The case table in HTML, under its caption."""
    head = "".join(f"<th>{html_text(h)}</th>" for h in heads)
    body = "".join("<tr>" + "".join(f"<td>{html_text(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<h2>Cases</h2><p>{html_text(CASE_CAPTION)}</p><table><tr>{head}</tr>{body}</table>"
